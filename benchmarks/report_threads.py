"""The sections of ``docs/performance.md`` on threads, the decoder's floors and the speed references
(issue 13), from the results dict of :func:`benchmarks.run.run`: every number comes from it."""

from __future__ import annotations


def _f(x, nd: int = 1) -> str:
    return "n/a" if x is None else f"{x:,.{nd}f}"


def _blocks(r: dict) -> int:
    """Column blocks of the bundled face's shapes product for the ``rig`` kind
    (:class:`facemotion_runtime.onnx_matmul.MatMulModel`)."""
    from facemotion_runtime.onnx_matmul import BLOCK_BYTES

    cols = 3 * r["faces"][0]["vertices"]
    step = max(64, BLOCK_BYTES // (4 * 52))
    return -(-cols // step)


def _vertex_blocks(r: dict) -> int:
    """Vertex blocks of the bundled face's ``linear`` decode (:class:`facemotion_runtime.linear_fit_model.LinearFitModel`)."""
    from facemotion_runtime.linear_fit_model import VERTEX_BLOCK

    return -(-r["faces"][0]["vertices"] // VERTEX_BLOCK)


def _s2d_runs(r: dict, frames: int, workers: int = 16) -> list[int]:
    """Rows per decoder run of a ``frames``-frame ``s2d`` call on ``workers`` threads, with the bundled face's
    decoder file (:func:`facemotion_runtime.session.balanced_runs`, padding included)."""
    from pathlib import Path

    from facemotion_runtime.api import DECODE_CHUNK
    from facemotion_runtime.session import balanced_runs

    from .floors import graph_decode_chunk

    chunk = graph_decode_chunk(Path(r["faces"][0]["models_dir"]) / "decoder.onnx", DECODE_CHUNK)
    return [size for _, _, size in balanced_runs(frames, chunk, workers)]


def _b2b_row(by_face: dict) -> dict:
    """One measured row of the back-to-back table (its settings are the same for all)."""
    first = next(iter(by_face.values()), {})
    return next((v for v in first.values() if isinstance(v, dict)), {})


def rows_of(by_face: dict) -> str:
    """The timed calls per process of the back-to-back rows (as measured)."""
    return str(_b2b_row(by_face).get("repeats", "n/a"))


def warm_of(by_face: dict) -> str:
    """The untimed calls per process before them (as measured; 2 before the warm-up was recorded)."""
    return str(_b2b_row(by_face).get("warmup", 2))


def _rounds(by_face: dict) -> str:
    """Interleaved rounds of the back-to-back rows (as measured; 2 before the count was recorded)."""
    return str(_b2b_row(by_face).get("rounds", 2))


def threads_section(r: dict) -> list[str]:
    cpus = r["default_threads"]
    L = ["## Threads", "",
         "Each row is one process of its own (`python -m benchmarks.children transition`), run one after the "
         "other: `FaceMotion.generate` of one 30-frame transition, median wall ms (CPU ms of the process in "
         "brackets) over the repeats, with a pause longer than onnxruntime's spin time before each timed call. "
         "`shipped` = the models folder as shipped, `fused` = the same weights with the decoder as "
         "`export.fused_graph`, `fused_small` (procedural face) = the smaller S2D-Dec of "
         "`docs/performance_small_model.md` as `export.fused_graph`, `legacy_pools` = the shipped folder with the sessions as they were before issue 13 "
         f"(generator and decoder each with an intra-op pool of `threads` workers, decoder runs one after the other), "
         "`os_placement` = the shipped folder with the helper threads where the OS puts them (no "
         "`facemotion_runtime.helper_threads` placement). "
         f"The default thread count here is {cpus} (the CPUs this process may use).", "",
         "| face | graph | " + " | ".join(f"{t} thread{'s' if t > 1 else ''}" for t in range(1, cpus + 1)) + " |",
         "|---|---|" + "---|" * cpus]
    for face, graphs in r["isolated"].items():
        for g, rows in graphs.items():
            cells = [f"{_f(rows[str(t)]['median_ms'])} ({_f(rows[str(t)]['cpu_ms'])})" if str(t) in rows else "n/a"
                     for t in range(1, cpus + 1)]
            L.append(f"| {face} | {g} | " + " | ".join(cells) + " |")
    by_face = r.get("back_to_back_by_face") or {}
    if by_face:
        L += ["", "The same, back-to-back (no pause before a call: a stream, a batch, a busy server), each face's "
              f"reported graph, the fastest of {_rounds(by_face)} interleaved rounds of fresh processes, each timing "
              f"{rows_of(by_face)} calls after {warm_of(by_face)} untimed ones (a pool's second thread runs its first "
              "10-20 back-to-back calls up to 2x slower before it settles); the `*_back_to_back` goals read these:", "",
              "| face | graph | " + " | ".join(f"{t} thread{'s' if t > 1 else ''}" for t in range(1, cpus + 1)) + " |",
              "|---|---|" + "---|" * cpus]
        for face, rows in by_face.items():
            cells = [f"{_f(rows[str(t)]['median_ms'])} ({_f(rows[str(t)]['cpu_ms'])})" if str(t) in rows else "n/a"
                     for t in range(1, cpus + 1)]
            L.append(f"| {face} | {rows['graph']} | " + " | ".join(cells) + " |")
    sp = r["threads_speedup_by_graph"]
    b2b, ie = r.get("back_to_back") or {}, r.get("idle_effect") or {}
    tt, tp = ie.get("two_threads") or {}, ie.get("two_threads_placed") or {}
    L += ["", f"`threads_speedup` (bundled face as shipped, {cpus} threads vs 1, back-to-back calls in a fresh "
          f"process per thread count, the fastest of {_rounds(by_face)} interleaved rounds): **{_f(r['threads_speedup'], 2)}x** ("
          + ", ".join(f"{t} thread(s) {_f(v['median_ms'])} ms wall / {_f(v['cpu_ms'])} ms CPU" for t, v in b2b.items())
          + f"); after an idle pause of 50 ms before each call (the table above): "
          f"**{_f(r.get('threads_speedup_after_idle', float('nan')), 2)}x** "
          f"({_f(r.get('threads_speedup_after_idle_os_placement', float('nan')), 2)}x with the helper threads where "
          "the OS puts them, the `os_placement` rows; the placement makes the default after idle "
          f"{_f(r.get('placement_gain_after_idle', float('nan')), 2)}x faster). Why placement matters here "
          "(`idle_effect`, same run): two threads hashing in-cache data (no memory traffic, no GIL) ran "
          f"{_f(tt.get('back_to_back', {}).get('parallel_speedup', float('nan')), 2)}x as fast as one back-to-back "
          f"but {_f(tt.get('after_idle', {}).get('parallel_speedup', float('nan')), 2)}x after a 50 ms sleep (tasks "
          f"of {_f(tt.get('back_to_back', {}).get('one_ms', float('nan')))} ms): after an idle pause this virtual "
          "machine's kernel wakes a thread on the CPU of the thread that woke it and moves it only milliseconds "
          "later (`sched_getcpu` in both threads reads the same CPU), and so does a caller waiting for the GIL a "
          "helper holds. With the runtime's placement (`facemotion_runtime.helper_threads`: inside a parallel "
          "call the caller stays on its CPU and the pool's threads are kept off it; the caller's mask is given "
          "back after the call) the same pair ran "
          f"{_f(tp.get('back_to_back', {}).get('parallel_speedup', float('nan')), 2)}x back-to-back and "
          f"{_f(tp.get('after_idle', {}).get('parallel_speedup', float('nan')), 2)}x after the sleep. What is left "
          "after idle is colder memory (a numpy pass over 7 MB "
          f"took {_f(ie.get('memory_pass', {}).get('ratio', float('nan')), 2)}x as long, a pure-CPU loop "
          f"{_f(ie.get('cpu_loop', {}).get('ratio', float('nan')), 2)}x) and the serial part of a call. "
          "Work that no worker has started when the calling thread is done (a helper still queued, the weights' "
          "solve) is done by the calling thread (`OnnxModel.run_tasks`, `OnnxModel.claim`), so a helper that starts "
          "late makes a call no slower than one thread would be. Back-to-back is what a "
          "stream (`generate_to`), a batch or a busy server sees; after-idle is one interactive call. "
          "Per graph and thread count (after idle): " + "; ".join(
              f"{face}/{g}: " + ", ".join(f"{t}: {_f(v, 2)}x" for t, v in rows.items())
              for face, graphs in sp.items() for g, rows in graphs.items()) + ".", "",
          "**What the defaults do, and why.** `FaceMotion.load(threads=N)` (default: the CPUs this process may "
          "use) is how many CPU threads a call computes on. With the `s2d` kind, frames are decoded in chunks of "
          f"{r.get('api_decode_chunk', 4)} (or the run size the decoder's export recorded), up to N chunks at the "
          "same time, each on a single-threaded onnxruntime session (the runs release the GIL). The bundled default "
          f"is `{r.get('default_decoder_kind', 'n/a')}`. With the `linear` kind and its landmark fit a call's frames "
          "are `c D' + W x + base` (the 52 coefficients times the shapes with their own landmark residual spread, "
          "plus the fit's spread of the requested landmark displacements): one five-node onnxruntime graph per "
          "fixed block of 1,024 vertices (`facemotion_runtime.linear_fit_model`: the product, the spread, its "
          "transpose to vertex order and the base in one run that writes its vertices' rows once; the same worker "
          "checks them, finite and within the coordinate bound, while they are in its caches, so the sequence "
          "does not scan its frames again, `facemotion_runtime.mesh_io.check_decoded`), N blocks at a "
          "time. The ARKit weights' bounded solve needs only the coefficients: it is submitted first to the pool's "
          "worker, which then joins the blocks, so all N threads work until the call's frames and weights are done "
          "(before, the solve ran beside a column-block product, then the spread, its transpose and the base add "
          "ran after it, mostly on one thread). The `rig` kind's product is a one-node `MatMul` "
          "(`facemotion_runtime.onnx_matmul`), one run per fixed block of the shapes' columns, N at a time, "
          "its solve before it. numpy's matmul did these products before: its BLAS "
          "pool used every core whatever N said (CPU ~2x the wall time at `threads=1`) and, for this shape, "
          "ran several times slower. The generator's one short run per call uses the caller's thread. "
          "No session owns an intra-op pool, so no worker spins after a run and steals the core the next stage "
          "needs (the `legacy_pools` rows: with an intra-op pool in each session the CPU time grows by the "
          "spinning, and the wall time with it where the cores are shared). A chunk's or block's result does not "
          "depend on how many run beside it, so the output is bit-identical for every thread count "
          "(`tests/test_runtime_threads.py`). On a 16-core machine the defaults give 16 workers: a 30-frame "
          f"transition has {len(_s2d_runs(r, 30))} decoder runs of {_s2d_runs(r, 30)[0]} frames (`s2d`), "
          f"{_vertex_blocks(r)} vertex blocks (`linear`) or {_blocks(r)} "
          f"column blocks (`rig`) on the bundled face, so at most {max(len(_s2d_runs(r, 30)), _vertex_blocks(r))} cores "
          "work on one transition (the rest stay idle, they do not spin), and a long sequence's 64-frame output "
          f"chunks ({len(_s2d_runs(r, 64))} decoder runs each with `s2d`) use {len(_s2d_runs(r, 64))}. A decoder run has "
          "at least 8 frames: each run has a fixed cost (`docs/results/decoder_graphs.json`, the fused graph at other "
          "run sizes). Intra-op threads would not do "
          "better there: the decoder's kernels are tens of microseconds long (see the profile below), so 16 "
          "threads per kernel mostly synchronise, and the serial part of a call (the generator, the SRVF "
          "composition, the blendshape solve) bounds what any split of one transition can gain; "
          "concurrency over requests (one `FaceMotion` serves several threads; each call's runs share the "
          "process's cores) is what scales to 16.", ""]
    return L


def floors_section(r: dict) -> list[str]:
    bw, dram = r["copy_bandwidth"]["cache"], r["copy_bandwidth"]["dram"]
    L = ["## The decoder against the machine's floors", "",
         f"Floors measured in this run: sgemm peak {_f(r['sgemm_peak_gflops']['1'])} GFLOP/s on 1 thread; copy "
         f"bandwidth {_f(bw['peak_gbps'], 1)} GB/s in the caches (best of `np.copyto` of {bw['megabytes']} MB, "
         f"read + write; median {_f(bw['median_gbps'], 1)}), {_f(dram['peak_gbps'], 1)} GB/s from memory "
         f"({dram['megabytes']} MB); the floor uses the cache figure, since a decoder run of a few frames works "
         "in the caches. FLOPs per frame are counted from each graph "
         "(`benchmarks.flops`); bytes per frame are every node's inputs read and outputs written at "
         f"{r.get('api_decode_chunk', 4)} frames per run (`benchmarks.floors`). Measured = the decoder alone, "
         "30 frames in runs of the API's chunk, 1 thread. A fraction of 1 would be the decoder running at the "
         "sgemm peak on its FLOPs, or at the copy bandwidth on its bytes.", "",
         "| face | graph | ONNX nodes | MFLOP / frame | MB / frame | measured ms / frame | sgemm floor ms | fraction | "
         "bandwidth floor ms | fraction |", "|---|---|---|---|---|---|---|---|---|---|"]
    for face, graphs in r["floors"].items():
        for g, v in graphs.items():
            L.append(f"| {face} | {g} | {v.get('nodes', 'n/a')} | {_f(v['flops_per_frame'] / 1e6)} | "
                     f"{_f(v['bytes_per_frame'] / 1e6)} | "
                     f"{_f(v['measured_ms_per_frame'], 3)} | {_f(v['sgemm_floor_ms_per_frame'], 3)} | "
                     f"{_f(v['sgemm_floor_fraction'], 3)} | {_f(v['bandwidth_floor_ms_per_frame'], 3)} | "
                     f"{_f(v['bandwidth_floor_fraction'], 3)} |")
    L += ["", "`shipped` = the decoder file in the models folder; on the torch module's weights: `plain` = its "
          "export as is (the reference graph), `fast` = FastS2D, `fused` = `export.fused_graph`. The fused graph "
          "folds the first Linear into the first spiral convolution (one Gemm) and each up-sampling into the next "
          "spiral convolution: `Z_s = h W_s` on the coarse level, then each fine vertex sums its ~22 weighted rows "
          "of `Z` (a sparse matrix with <= 27 non-zeros per row, as one Gather + a batched MatMul per block of "
          "fine vertices). That is about a third of the FLOPs and fewer bytes; what made it fast was cutting each "
          "level's Gather + MatMul into blocks of ~12,000 gathered floats per frame, so the gathered rows are still "
          "in the caches when the MatMul reads them (one pair per level was no faster than FastS2D; the blocks make "
          "it more, smaller kernels: the node counts above), running up to 32 frames per run (its `decode_chunk` "
          "metadata; the runtime pads a run to a multiple of 8 frames, `facemotion_runtime.session.balanced_runs`), and (issue 13) keeping the frames last inside the graph, `(V, C, B)`: each level's `Z` is one "
          "broadcast MatMul `W^T (S C_out, C_in) x h (V, C_in, B)` whose rows are contiguous `(C_out, B)` blocks, "
          "instead of `S` GEMMs with `N = C_out` (3 on the last level) in the `(V, B, C)` layout, and the output "
          "needs one Transpose (`python -m benchmarks.decoder_graphs`: `fused` against `fused_vbc`, "
          "docs/results/decoder_graphs.json), and sorting every level's fine vertices by their number of terms, "
          "the last level's too, which then goes back to mesh order in one Gather of whole vertices: its blocks "
          "store 1.7 % zero-weight padding instead of 22 % (`fused` against `fused_mesh_order` in the same "
          "benchmark). onnxruntime's `SparseToDenseMatMul` (contrib) skips the gathered copy, "
          "but onnxruntime turns a sparse initializer into a dense one when it loads a model; fed at run time as "
          "a CSR or COO `SparseTensor` it was slower than the blocked Gathers, on every level "
          "(`sparse_fed` in the same benchmark), so the decoder contract stays dense.", ""]
    return L


def peers_section(r: dict) -> list[str]:
    L = ["## Speed references: one 30-frame decode, 1 thread", "",
         "Same run, interleaved calls, median ms (`benchmarks.peers`): the shipped decoder file and, on the torch "
         "module's weights, its plain export (the reference graph), FastS2D and the fused graph on onnxruntime "
         "(runs of the API's chunk), torch eager on the same weights (30 frames in one call), "
         "and what an expression rig would cost instead: a linear decoder (204 -> 3N GEMM) and a 52-blendshape "
         "rig evaluation (weights x blendshapes + neutral) with numpy, and the same as the runtime's `linear` / "
         "`rig` kinds run it (`onnx_matmul`, 1 thread).", "",
         "| face | onnx shipped file | onnx plain | onnx FastS2D | onnx fused | torch eager | torch eager / fused | "
         "linear decoder | 52-blendshape rig | 52-blendshape rig (runtime) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for face, p in r["peers"].items():
        L.append(f"| {face} | {_f(p['onnx_shipped_graph'], 2)} | {_f(p.get('onnx_plain_graph'), 2)} | "
                 f"{_f(p.get('onnx_fast_graph'), 2)} | {_f(p.get('onnx_fused_graph'), 2)} | "
                 f"{_f(p['torch_eager'], 2)} | {_f(p.get('torch_eager_over_fused_graph'), 2)}x | "
                 f"{_f(p['linear_decoder'], 2)} | {_f(p['rig_52_blendshapes'], 2)} | "
                 f"{_f(p.get('rig_52_blendshapes_runtime'), 2)} |")
    tc = r.get("torch_compile")
    if tc:
        L += ["", ("`torch.compile` (inductor, CPU, 1 thread, bundled decoder, 30 frames in one call): works on this "
                   f"machine; compile + first call {_f(tc['compile_s'])} s, then {_f(tc['compiled_ms'], 2)} ms per call "
                   f"against {_f(tc['eager_ms'], 2)} ms eager in the same child process (max difference "
                   f"{tc['max_abs_mm']:.1e} mm).") if tc.get("works") else
              f"`torch.compile` does not work on this machine: {tc['error']}"]
    by = r["transition_ms_by_face"]

    def small(v: dict) -> str:
        full = v.get("full_size")
        if not full:
            return ""
        return (f"; that is the smaller S2D-Dec `{v['graph']}` (channels {tuple(v['channels'])}, untrained here; trained "
                f"on the same data it was ~0.006-0.013 mm less accurate than the full size: {v['accuracy']}), the "
                f"full-size one (`{full['graph']}`) {_f(full['1'])} ms on 1 thread, {_f(full['default'])} ms with the defaults")

    L += ["", "30-frame transition (API, isolated process) per face: " + "; ".join(
        f"**{role}** ({v['face']}, {v['vertices']:,} vertices) {_f(v['1'])} ms on 1 thread, {_f(v['default'])} ms "
        f"with the defaults (graph {v['graph']}; fastest graph on 1 thread: {v['fastest_graph']}, "
        f"{_f(v['fastest_1'])} ms{small(v)})"
        for role, v in by.items()) + "."]
    kinds = r.get("decoder_kinds")
    if kinds:
        L += ["", "The bundle's decoder kinds (`FaceMotion.load(decoder=...)`), 30-frame transition, isolated process: " +
              "; ".join(f"**{k}** " + ", ".join(f"{_f(v['median_ms'])} ms on {t} thread(s)" for t, v in rows.items())
                        for k, rows in kinds.items()) + "."]
    st = r.get("rss_stream_3000")
    if st:
        L += ["", f"Streaming {st['frames']:,} frames to a `.glb` (`generate_to`, fresh process, 1 thread): peak RSS "
              f"{_f(st['maxrss_mb'])} MB, {_f(st['seconds'])} s, {_f(st['glb_mb'])} MB file."]
    return L + [""]
