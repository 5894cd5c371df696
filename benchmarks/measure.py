"""The benchmark's measurements; each returns plain JSON-able dicts (times in ms unless named ``_s``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .bench_models import REPO, Setup, decoder_kind
from .flops import decoder_flops_per_frame
from .pipeline import ApiTransition, OrtTransition, TorchTransition
from .timing import threads as thread_limit

PAUSE_S = 0.04  # untimed, before each timed call: longer than onnxruntime's spin time (a few ms)


def interleaved_ms(fns: dict[str, Callable[[], object]], repeats: int, warmup: int = 2,
                   pause_s: float = PAUSE_S) -> dict[str, dict]:
    """Median/p10/p90 ms (and CPU ms) of each function, called in turn (a, b, c, a, b, c, ...) so load drifts
    hit all alike; an untimed pause before each call lets the previous one's spinning workers go idle."""
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            time.sleep(pause_s)
            c0, t0 = time.process_time(), time.perf_counter()
            fn()
            times[k].append((time.perf_counter() - t0) * 1e3)
            cpu[k].append((time.process_time() - c0) * 1e3)
    # cpu_ms: CPU time of this process (all its threads) -- on a shared machine, with 1 thread, close to
    # what the wall time would be on an idle one
    return {k: {"median_ms": float(np.median(v)), "p10_ms": float(np.percentile(v, 10)),
                "p90_ms": float(np.percentile(v, 90)), "cpu_ms": float(np.median(cpu[k])), "repeats": repeats}
            for k, v in times.items()}


def transitions(setup: Setup, thread_counts: list[int], repeats: int, warmup: int = 2,
                variants: bool = True) -> dict:
    """One 30-frame transition: API (shipped path), torch eager and (``variants``, 1 thread only: their
    sessions own intra-op pools whose spinning workers would steal from the others beside them) the bare
    onnxruntime stages and the FastS2D decoder graph; per thread count. Interleaved in this process: the
    isolated per-process timings are :mod:`benchmarks.isolated`'s."""
    out: dict = {}
    for t in thread_counts:
        with thread_limit(t):
            fns = {"api": ApiTransition(setup.models_dir, t),
                   "torch_eager": TorchTransition(setup.generator.torch_module, setup.decoder.torch_module,
                                                  setup.face, setup.generator.onnx_path)}
            if variants and t == 1:
                fns["ort_stages"] = OrtTransition(setup.generator.onnx_path, setup.decoder.onnx_path, setup.face, t)
            if variants and t == 1 and setup.fast_decoder is not None:
                fns["ort_stages_fast_decoder"] = OrtTransition(setup.generator.onnx_path, setup.fast_decoder,
                                                               setup.face, t)
            res = interleaved_ms(fns, repeats, warmup)
        for v in res.values():
            v["frames_per_s"] = 30.0 / (v["median_ms"] / 1e3)
        res["speedup_vs_torch"] = res["torch_eager"]["median_ms"] / res["api"]["median_ms"]
        out[str(t)] = res
    return out


def chunk_sweep(setup: Setup, chunks: list[int], repeats: int, t: int = 1, extra: dict[str, Path] | None = None) -> dict:
    """The API transition against the decode chunk (frames per decoder run), shipped and FastS2D graphs (and
    the models folders in ``extra``, e.g. the fused graph's)."""
    from .bench_models import make_bundle

    dirs = {"shipped_graph": setup.models_dir} | dict(extra or {})
    if setup.fast_decoder is not None:
        dirs["fast_graph"] = make_bundle(f"{setup.face.name}-fast", setup.face, setup.models_dir / "generator.onnx",
                                         setup.fast_decoder)
    fns = {f"{g}/chunk{c}": ApiTransition(d, t, chunk=c) for g, d in dirs.items() for c in chunks}
    with thread_limit(t):
        res = interleaved_ms(fns, repeats)
    out: dict = {}
    for key, v in res.items():
        g, c = key.split("/chunk")
        out.setdefault(g, []).append({"chunk": int(c), "median_ms": v["median_ms"]})
    return out


def decoder_throughput(setup: Setup, thread_counts: list[int], batches: list[int], repeats: int,
                       peak: dict[str, float]) -> dict:
    """Decoder frames/s and GFLOP/s against batch size, as a fraction of the sgemm peak."""
    import onnxruntime as ort
    from facemotion_runtime.session import session_options

    counted = decoder_flops_per_frame(setup.decoder.onnx_path)
    analytic = getattr(setup.decoder.torch_module, "flops_per_frame", lambda: None)()
    out = {"flops_per_frame_onnx": counted, "flops_per_frame_model": analytic,
           "decoder": decoder_kind(setup.decoder.torch_module), "by_threads": {}}
    rng = np.random.default_rng(0)
    graphs = {"shipped_graph": setup.decoder.onnx_path}
    if setup.fast_decoder is not None:
        graphs["fast_graph"] = setup.fast_decoder
    for t in thread_counts:
        sessions = {k: ort.InferenceSession(str(p), session_options(t), providers=["CPUExecutionProvider"])
                    for k, p in graphs.items()}
        rows = []
        for b in batches:
            x = rng.standard_normal((b, 68, 3)).astype(np.float32)
            reps = max(3, repeats * 8 // max(b, 8))  # fewer runs of the big batches (each is long)
            ms = interleaved_ms({k: (lambda s=s, x=x: s.run(None, {"landmark_displacement": x}))
                                 for k, s in sessions.items()}, reps, warmup=1)
            sec = ms["shipped_graph"]["median_ms"] / 1e3
            gflops = counted["total"] * b / sec / 1e9
            row = {"batch": b, "median_ms": ms["shipped_graph"]["median_ms"], "frames_per_s": b / sec,
                   "gflops": gflops, "fraction_of_sgemm_peak": gflops / peak[str(t)]}
            if "fast_graph" in ms:
                row["fast_graph_median_ms"] = ms["fast_graph"]["median_ms"]
                row["fast_graph_frames_per_s"] = b / (ms["fast_graph"]["median_ms"] / 1e3)
            rows.append(row)
        out["by_threads"][str(t)] = rows
    return out


def decoder_profile(setup: Setup, batch: int = 30, runs: int = 5) -> dict:
    """Share of decoder time per ONNX op type and the five slowest nodes (onnxruntime profiler, 1 thread)."""
    import onnxruntime as ort
    from facemotion_runtime.session import session_options

    with tempfile.TemporaryDirectory() as tmp:
        opts = session_options(1)
        opts.enable_profiling = True
        opts.profile_file_prefix = str(Path(tmp) / "prof")
        sess = ort.InferenceSession(str(setup.decoder.onnx_path), opts, providers=["CPUExecutionProvider"])
        x = np.random.default_rng(0).standard_normal((batch, 68, 3)).astype(np.float32)
        for _ in range(runs):
            sess.run(None, {"landmark_displacement": x})
        events = json.loads(Path(sess.end_profiling()).read_text())
    by_op, by_node = Counter(), Counter()
    for e in events:
        if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
            by_op[e["args"]["op_name"]] += e["dur"]
            by_node[e["name"].removesuffix("_kernel_time")] += e["dur"]
    total = sum(by_op.values()) or 1
    return {"batch": batch, "kernel_ms_per_run": total / runs / 1e3,
            "share_by_op": {k: v / total for k, v in by_op.most_common()},
            "slowest_nodes": [{"node": k, "share": v / total} for k, v in by_node.most_common(5)]}


def frame_scaling(setup: Setup, counts: list[int], repeats: int, t: int = 1) -> list[dict]:
    """``generate`` time against sequence length (chained 30-frame transitions), ``t`` threads."""
    api = ApiTransition(setup.models_dir, t)
    rows = []
    with thread_limit(t):
        for k in counts:
            ms = interleaved_ms({"g": lambda k=k: api(transitions=k)}, max(3, repeats // k), warmup=1)["g"]
            frames = 29 * k + 1
            rows.append({"transitions": k, "frames": frames, "median_ms": ms["median_ms"],
                         "ms_per_frame": ms["median_ms"] / frames})
    return rows


def _child(args: list[str], timeout: float = 600) -> dict:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), str(REPO / "runtime")]))
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-m", "benchmarks.children", *args], capture_output=True, text=True,
                         timeout=timeout, cwd=REPO, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"benchmark child {args} failed: {res.stderr[-2000:]}")
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = time.perf_counter() - t0
    return out


def import_times() -> dict:
    """Seconds to import each run-time dependency in a fresh process (numpy, onnxruntime, trimesh)."""
    code = ("import time,json;r={}\nfor m in ('numpy','onnxruntime','trimesh'):\n t=time.perf_counter();"
            "__import__(m);r[m]=time.perf_counter()-t\nprint(json.dumps(r))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    return json.loads(res.stdout)


def cold_start(models_dir: Path, runs: int, t: int = 1) -> dict:
    """Fresh processes: import + load + first generate (median over ``runs``; the first run listed apart)."""
    rows = [_child(["cold", "--models", str(models_dir), "--threads", str(t)]) for _ in range(runs)]
    keys = ("import_s", "load_s", "sessions_s", "first_run_s", "first_generate_s", "cold_start_s", "process_wall_s")
    return {"runs": rows, "first": rows[0], "median": {k: float(np.median([r[k] for r in rows])) for k in keys}}


def rss_by_chunk(models_dir: Path, frames: int, chunks: list[int], t: int = 1) -> list[dict]:
    """Peak RSS of ``generate_to(.glb)`` against the decode/write chunk."""
    return [_child(["rss", "--models", str(models_dir), "--threads", str(t), "--mode", "stream", "--frames",
                    str(frames), "--chunk", str(c)]) | {"chunk": c} for c in chunks]


def peak_rss(models_dir: Path, frame_counts: list[int], t: int = 1, with_load: bool = True) -> dict:
    """Peak RSS (MB) of fresh processes: models only, whole-sequence ``generate``, chunked ``generate_to``."""
    out = {"load": _child(["rss", "--models", str(models_dir), "--threads", str(t), "--mode", "load"])
           if with_load else None}
    for mode in ("memory", "stream"):
        out[mode] = [_child(["rss", "--models", str(models_dir), "--threads", str(t), "--mode", mode,
                             "--frames", str(n)]) for n in frame_counts]
    return out


def wheel_size() -> dict:
    """Build the wheel (``pip wheel --no-deps --no-build-isolation .``) into a temp dir and measure it."""
    import zipfile

    with tempfile.TemporaryDirectory() as tmp:
        res = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                              "-w", tmp, str(REPO)], capture_output=True, text=True, timeout=600)
        wheels = list(Path(tmp).glob("*.whl"))
        if res.returncode != 0 or not wheels:
            return {"wheel_mb": None, "error": res.stderr[-1000:]}
        with zipfile.ZipFile(wheels[0]) as zf:
            biggest = sorted(((i.compress_size, i.filename) for i in zf.infolist()), reverse=True)[:5]
        return {"wheel_mb": wheels[0].stat().st_size / 1e6, "name": wheels[0].name,
                "largest_members": [{"file": n, "compressed_mb": s / 1e6} for s, n in biggest]}
