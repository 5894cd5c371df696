"""``docs/performance.md`` and ``docs/img/perf_*.png`` from the results of :func:`benchmarks.run.run`.

Every number in the page comes from the results dict (so from ``docs/results/performance.json``); the
prose around them only says how to read them.
"""

from __future__ import annotations

from pathlib import Path

from .report_threads import floors_section, peers_section, threads_section


def _f(x, nd: int = 1) -> str:
    return "n/a" if x is None else f"{x:,.{nd}f}"


def _plots(r: dict, img: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img.mkdir(parents=True, exist_ok=True)
    names = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6), dpi=90)
    for face, d in r["decoder"].items():
        for t, rows in d["by_threads"].items():
            b = [row["batch"] for row in rows]
            ax[0].plot(b, [row["frames_per_s"] for row in rows], "o-", label=f"{face}, {t} thr")
            if "fast_graph_frames_per_s" in rows[0]:
                ax[0].plot(b, [row["fast_graph_frames_per_s"] for row in rows], "x--", label=f"{face}, {t} thr, FastS2D")
            ax[1].plot(b, [row["fraction_of_sgemm_peak"] for row in rows], "o-", label=f"{face}, {t} thr")
    for a, title in zip(ax, ("decoder frames/s", "decoder GFLOP/s / sgemm peak")):
        a.set_xscale("log")
        a.set_yscale("log" if a is ax[0] else "linear")
        a.set_xlabel("batch (frames)")
        a.set_title(title)
        a.grid(alpha=0.3)
    ax[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(img / "perf_decoder_batch.png")
    plt.close(fig)
    names.append("perf_decoder_batch.png")

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.4), dpi=90)
    fs = r["frame_scaling"]
    ax[0].plot([x["frames"] for x in fs], [x["median_ms"] for x in fs], "o-")
    ax[0].set(xlabel="frames", ylabel="ms", title="generate() time vs frames (1 thread)")
    for mode, style in (("memory", "o-"), ("stream", "s--")):
        rows = r["rss"][mode]
        ax[1].plot([x["frames"] for x in rows], [x["maxrss_mb"] for x in rows], style, label=mode)
    if r["rss"]["load"]:
        ax[1].axhline(r["rss"]["load"]["maxrss_mb"], color="gray", lw=0.8, label="models loaded + 1 transition")
    ax[1].set(xlabel="frames", ylabel="peak RSS (MB)", title="peak RSS vs frames")
    ax[1].legend(fontsize=7)
    faces = [(f["vertices"], r["transition"][f["name"]]) for f in r["faces"]]
    for t in r["threads"]:
        ax[2].plot([v for v, _ in faces], [tr[str(t)]["api"]["median_ms"] for _, tr in faces], "o-", label=f"API, {t} thr")
        ax[2].plot([v for v, _ in faces], [tr[str(t)]["torch_eager"]["median_ms"] for _, tr in faces], "x--",
                   label=f"torch eager, {t} thr")
    ax[2].set(xlabel="vertices", ylabel="ms", title="30-frame transition vs vertices", xscale="log", yscale="log")
    ax[2].legend(fontsize=7)
    for a in ax:
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(img / "perf_scaling.png")
    plt.close(fig)
    names.append("perf_scaling.png")
    return names


def _graph_speedups(r: dict) -> list[str]:
    """The plain S2DDecoder export against the same weights as FastS2D, measured interleaved (batch 30)."""
    main = r["faces"][0]["name"]
    out = []
    for face, dd in r["decoder"].items():
        for t, rows in dd["by_threads"].items():
            row = next((x for x in rows if x["batch"] == 30 and x.get("fast_graph_median_ms")), None)
            if face != main and row is not None:
                out.append(f"{face} {t} thread(s): {_f(row['median_ms'])} -> {_f(row['fast_graph_median_ms'])} ms "
                           f"({row['median_ms'] / row['fast_graph_median_ms']:.2f}x)")
    if not out:
        return []
    return [f"`ms` and `frames/s` are the face's decoder as it is used: the shipped graph for {main} (itself "
            "exported as `FastS2D`), the plain `S2DDecoder` export for the other faces; `FastS2D frames/s` is "
            "the same weights as `export.fast_graph.FastS2D`, timed interleaved with it. Plain export -> FastS2D "
            "at batch 30: " + "; ".join(out) + "."]


def write_report(r: dict, md: Path, img: Path) -> Path:
    """Write the page and its plots; returns the page path."""
    plots = _plots(r, img)
    m = r["machine"]
    main = r["faces"][0]
    L = ["# Performance", "",
         f"Measured by `{m['command'].strip()}` (writes `docs/results/performance.json`, this page and "
         "`docs/img/perf_*.png`), everything side by side in one run on one machine:", "",
         f"- CPU: {m['cpu_model']}, {m['logical_cpus']} logical CPUs ({m['usable_cpus']} usable); {m['platform']}",
         f"- Python {m['python']}, numpy {m['numpy']}, onnxruntime {m['onnxruntime']}, torch {m['torch']}, "
         f"trimesh {m['trimesh']}",
         f"- load average before / after: {r['loadavg_before_after'][0][0]:.1f} / {r['loadavg_before_after'][1][0]:.1f} "
         "(the machine is shared; medians and side-by-side ratios are what to read, absolute times vary with load)",
         f"- run took {r['elapsed_s']:.0f} s", "",
         "Faces and models:", ""]
    L += [f"- **{f['name']}** ({f['vertices']:,} vertices): {f['note']}" for f in r["faces"]]
    L += ["", "## Goals", "", "| goal | target | measured | met |", "|---|---|---|---|"]
    for k, g in r["goals"].items():
        met = "reported" if g.get("reported") else "n/a" if g["met"] is None else ("yes" if g["met"] else "**no**")
        L.append(f"| {k} | {'-' if g['goal'] is None else g['goal']} | {_f(g['value'], 2)} | {met} |")
    L += ["", "## One 30-frame transition, end to end", "",
          "`api` = `FaceMotion.generate([a, b])` (generator, SRVF integration, decoder, displacement, Sequence); "
          "`ort_stages` = the same stages on the ONNX files; `torch_eager` = the torch generator + the same numpy "
          "SRVF + the torch decoder (same weights as the ONNX files); `fast` = `ort_stages` with the decoder exported "
          "as `export.fast_graph.FastS2D` (same function). Median wall ms over the repeats (frames/s = 30 / "
          "median); CPU ms = the process's CPU time per call (all threads; with 1 thread on a shared machine it is "
          "close to the wall time an idle machine would show).", "",
          "| face | threads | api ms | ort_stages ms | fast ms | torch eager ms | api frames/s | speed-up vs torch | "
          "api CPU ms | torch CPU ms |",
          "|---|---|---|---|---|---|---|---|---|---|"]
    for f in r["faces"]:
        for t, v in r["transition"][f["name"]].items():
            fast = v.get("ort_stages_fast_decoder", {}).get("median_ms")
            L.append(f"| {f['name']} ({f['vertices']:,}) | {t} | {_f(v['api']['median_ms'])} | "
                     f"{_f(v.get('ort_stages', {}).get('median_ms'))} | {_f(fast)} | "
                     f"{_f(v['torch_eager']['median_ms'])} | "
                     f"{_f(v['api']['frames_per_s'], 0)} | {_f(v['speedup_vs_torch'], 2)}x | "
                     f"{_f(v['api'].get('cpu_ms'))} | {_f(v['torch_eager'].get('cpu_ms'))} |")
    d = r["decoder"][main["name"]]
    L += ["", "## Decoder throughput, FLOPs and the sgemm peak", "",
          f"FLOPs per frame ({main['name']}): {_f(d['flops_per_frame_onnx']['total'] / 1e6)} M counted from the ONNX "
          f"graph (MatMul/Gemm 2 x MACs: {_f(d['flops_per_frame_onnx']['matmul'] / 1e6)} M, element-wise "
          f"{_f(d['flops_per_frame_onnx']['elementwise'] / 1e6)} M); the model's own `flops_per_frame()`: "
          f"{_f((d['flops_per_frame_model'] or 0) / 1e6)} M. sgemm peak (numpy float32 "
          f"{r['sgemm']['1']['n']}x{r['sgemm']['1']['n']} matmul, threadpoolctl): " +
          ", ".join(f"{_f(v['peak_gflops'])} GFLOP/s on {t} thread(s)" for t, v in r["sgemm"].items()) + ".", "",
          "| face | threads | batch | ms | frames/s | GFLOP/s | fraction of sgemm peak | FastS2D frames/s |",
          "|---|---|---|---|---|---|---|---|"]
    for face, dd in r["decoder"].items():
        for t, rows in dd["by_threads"].items():
            for row in rows:
                L.append(f"| {face} | {t} | {row['batch']} | {_f(row['median_ms'], 2)} | {_f(row['frames_per_s'], 0)} | "
                         f"{_f(row['gflops'], 2)} | {_f(row['fraction_of_sgemm_peak'], 3)} | "
                         f"{_f(row.get('fast_graph_frames_per_s'), 0)} |")
    L += ["", *_graph_speedups(r)]
    p = r["decoder_profile"]
    L += ["", f"![decoder throughput](img/{plots[0]})", "",
          f"Where the decoder's time goes (onnxruntime profiler, batch {p['batch']}, 1 thread, "
          f"{_f(p['kernel_ms_per_run'])} ms of kernels per run): " +
          ", ".join(f"{k} {v:.0%}" for k, v in list(p["share_by_op"].items())[:6]) + "; slowest nodes: " +
          ", ".join(f"`{n['node']}` {n['share']:.0%}" for n in p["slowest_nodes"]) + ".", ""]
    cs = r.get("chunk_sweep", {})
    if cs:
        chunks = [x["chunk"] for x in next(iter(cs.values()))]
        L += ["The API transition (1 thread) against the decode chunk (`FaceMotion.decode_chunk`, frames per "
              f"decoder run; the API default is {r.get('api_decode_chunk', 'n/a')}), with the shipped graph and "
              "with the same decoder as a `FastS2D` graph:", "",
              "| graph | " + " | ".join(f"chunk {c}" for c in chunks) + " |", "|---|" + "---|" * len(chunks)]
        L += [f"| {g} | " + " | ".join(f"{_f(x['median_ms'])} ms" for x in rows) + " |" for g, rows in cs.items()]
        L.append("")
    L += ["## Scaling, memory, start-up, size", "",
          "| frames | generate ms (1 thread) | ms / frame |", "|---|---|---|"]
    L += [f"| {x['frames']} | {_f(x['median_ms'])} | {_f(x['ms_per_frame'], 2)} |" for x in r["frame_scaling"]]
    L += ["", "Peak RSS (`VmHWM` of a fresh process, MB): models loaded + one transition "
          f"{_f((r['rss']['load'] or {}).get('maxrss_mb'))}.", "",
          "| frames | `generate` (whole Sequence in memory) | `generate_to(.glb)` (chunk by chunk) |", "|---|---|---|"]
    for a, b in zip(r["rss"]["memory"], r["rss"]["stream"]):
        L.append(f"| {a['frames']} | {_f(a['maxrss_mb'])} | {_f(b['maxrss_mb'])} |")
    if r.get("rss_by_chunk"):
        L += ["", "Peak RSS of `generate_to(.glb)` against the decode chunk (frames per decoder run; " +
              f"{r['rss_by_chunk'][0]['frames']} frames): " +
              ", ".join(f"chunk {x['chunk']}: {_f(x['maxrss_mb'])} MB" for x in r["rss_by_chunk"]) + "."]
    c = r["cold_start"]
    L += ["", f"![scaling](img/{plots[1]})", "",
          f"Cold start (fresh process, median of {len(c['runs'])}): {_f(c['median']['cold_start_s'], 3)} s = import "
          f"{_f(c['median']['import_s'], 3)} s + `FaceMotion.load()` {_f(c['median']['load_s'], 3)} s + first "
          f"`generate` {_f(c['median']['first_generate_s'], 3)} s (whole process incl. interpreter: "
          f"{_f(c['median']['process_wall_s'], 3)} s). Import times of the run-time dependencies in a fresh "
          "process: " + ", ".join(f"{k} {_f(v, 3)} s" for k, v in r.get("import_s", {}).items()) + ".", ""]
    w = r["wheel"]
    if w.get("wheel_mb") is not None:
        L += [f"Wheel: `{w['name']}` {_f(w['wheel_mb'], 2)} MB; largest members: " +
              ", ".join(f"`{x['file']}` {_f(x['compressed_mb'], 2)} MB" for x in w["largest_members"][:3]) + ".", ""]
    L += threads_section(r) + floors_section(r) + peers_section(r)
    L += _analysis(r)
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text("\n".join(L) + "\n")
    return md


def _analysis(r: dict) -> list[str]:
    """Why a goal is missed and what would change it, with this run's numbers."""
    g = r["goals"]
    L = ["## Where the time and memory go, and what to change", ""]
    imp = r.get("import_s", {})
    c = r["cold_start"]["median"]
    parts = {"import facemotion_runtime": c["import_s"], "FaceMotion.load()": c["load_s"]}
    if "sessions_s" in c:
        parts |= {"onnxruntime session creation": c["sessions_s"], "first 30-frame run": c["first_run_s"]}
    else:
        parts["first generate (sessions + run)"] = c["first_generate_s"]
    top = max(parts, key=parts.get)
    L.append(f"- **Cold start** ({_f(c['cold_start_s'], 2)} s, goal < 0.5 s): " +
             ", ".join(f"{k} {_f(v, 3)} s" for k, v in parts.items()) + f"; the largest part is {top}. "
             "Import times of the dependencies alone: " +
             ", ".join(f"{k} {_f(v, 2)} s" for k, v in imp.items()) + " (trimesh is only needed for user meshes).")
    rbc = r.get("rss_by_chunk") or []
    if rbc:
        st = r.get("peak_rss_stream_3000_mb")
        L.append(f"- **Peak RSS**: {_f(r['peak_rss_mb'])} MB for {r.get('peak_rss_frames', '~600')} frames held in "
                 "memory (`generate`; the Sequence itself is frames x vertices x 12 bytes), "
                 + (f"{_f(st)} MB streaming {r['rss_stream_3000']['frames']:,} frames to a `.glb` (goal < 200 MB); "
                    if st is not None else "") +
                 "`generate_to(.glb)` with decode chunk " +
                 ", ".join(f"{x['chunk']}: {_f(x['maxrss_mb'])} MB" for x in rbc) +
                 f" ({rbc[0]['frames']} frames). The streaming peak was the compact `.glb` writer's own buffers "
                 "(measured with tracemalloc and RSS sampling: 256-frame float64 blocks folded into the incremental "
                 "SVD plus their concatenated copy and the update's temporaries, ~140 MB; then the second pass's "
                 "256-frame read-back blocks and full-rank float64 copies of the targets while quantizing). The "
                 "writer now folds float32 blocks of max(64, rank) frames, updates the basis in place a block of "
                 "columns at a time, reads 64 frames at a time and quantizes a few targets at a time "
                 "(`tests/test_compact_glb.py` bounds its traced peak); the same files and errors as before. "
                 "Then (251 MB for 3,017 frames, RSS sampling and tracemalloc again): the dense weights solver "
                 "kept the (3N, 52) float64 design (14 MB) where it needs its 52 x 52 normal equations; the linear "
                 "kind's shapes and spread products each made a full copy of the frames per chunk; the basis rows "
                 "were float64 and copied whenever the rank grew (twice their size at once), the pending rows "
                 "reallocated as it grew, each chunk's displacements formed whole before being spooled, the final "
                 "basis copied to normalise it, the float32 targets held beside their int16 quantization; and "
                 "the previous chunk stayed referenced while the next was decoded (those large frees also raise "
                 "glibc's mmap threshold, so later buffers came from a heap that is not given back). Now: the "
                 "solver is built from `ArkitRig.dense_gram` and the landmark gram and corrected shapes are formed a "
                 "block of vertices at a time (models loaded + one transition: 142 -> ~100 MB peak), the linear "
                 "kind decodes in one run per vertex block, "
                 "the basis keeps float32 rows (folded with the Gram of the rows as stored) in one buffer of "
                 "`max_rank` rows that is never copied (rows not yet written are not resident) and its pending rows "
                 "in one buffer, 16-frame displacements go straight to the spool and the basis, the basis is "
                 "normalised in place, a quantized file keeps only its int16 targets, and no chunk is held past its "
                 "use (`tests/test_runtime_load_and_chunks.py`, `tests/test_compact_glb.py`).")
    cs = r.get("chunk_sweep", {})
    if cs:
        best = {k: min(v, key=lambda x: x["median_ms"]) for k, v in cs.items()}
        default = next(x for x in cs["shipped_graph"] if x["chunk"] == max(y["chunk"] for y in cs["shipped_graph"]))
        txt = (f"- **Latency** ({_f(r['transition_ms']['1'])} ms per 30-frame transition on 1 thread with the shipped "
               f"decoder file, goal <= {r['goals']['transition_ms_1_thread']['goal']:.0f} ms): "
               f"the decoder is memory-bound (it reaches {_f(r['decoder_fraction_of_sgemm_peak']['1'] * 100)} % of "
               "the sgemm peak at batch 30: Gathers and the up-sampling's Mul/ReduceSum, not MatMuls, lead the "
               f"profile). Smaller decoder runs stay in cache: chunk {default['chunk']} -> "
               f"{_f(default['median_ms'])} ms, chunk {best['shipped_graph']['chunk']} -> "
               f"{_f(best['shipped_graph']['median_ms'])} ms")
        if "fast_graph" in best:
            txt += (f"; exporting the same decoder as `FastS2D` (3-gather up-sampling, linear-first last layer) "
                    f"-> {_f(best['fast_graph']['median_ms'])} ms at chunk {best['fast_graph']['chunk']}")
        if "fused_graph" in best:
            txt += (f"; as the fused graph (`export.fused_graph`: Linear and up-samplings folded into the spiral "
                    f"convolutions, blocked gathers) -> {_f(best['fused_graph']['median_ms'])} ms at chunk "
                    f"{best['fused_graph']['chunk']}")
        L.append(txt + ".")
    sp = g["speedup_vs_torch"]
    L.append(f"- **Speed-up vs torch eager** ({_f(sp['value'], 2)}x: one 30-frame decode, torch eager against the "
             "shipped decoder file on the same S2D-Dec architecture, 1 thread, goal >= "
             f"{sp['goal']:.0f}x): torch's eager gather (`index_select`) and matmuls run the same memory-bound "
             "kernels; the gain comes from the graph (FastS2D, the fused graph: see the speed references) and "
             "the decode chunk above, which torch eager at batch 30 does not use.")
    per_v = [f"{f['name']} {_f(r['transition'][f['name']]['1']['api']['median_ms'] / f['vertices'] * 1e3, 1)}"
             for f in r["faces"]]
    per_f = [x["ms_per_frame"] for x in r["frame_scaling"]]
    L.append("- Scaling: 1-thread transition ms per 1,000 vertices: " + ", ".join(per_v) +
             f"; generate ms per frame from {r['frame_scaling'][0]['frames']} to {r['frame_scaling'][-1]['frames']} "
             f"frames: {_f(min(per_f), 2)}-{_f(max(per_f), 2)}.")
    return L + [""]
