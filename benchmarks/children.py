"""Measurements that need a fresh process: cold start and peak RSS. Prints one JSON line.

    python -m benchmarks.children cold --models DIR --threads 1
    python -m benchmarks.children rss --models DIR --threads 1 --frames 600 --mode stream|memory|load
    python -m benchmarks.children transition --models DIR --threads 2 [--repeats 20] [--legacy-pools] [--os-placement]

Only the standard library is imported before the clock starts, so ``cold`` times ``import
facemotion_runtime`` + ``FaceMotion.load()`` + the first ``generate`` of one 30-frame transition.
``rss`` reports the peak resident set (``VmHWM``, MB; see :func:`_maxrss_mb`) after generating ``frames`` frames: ``memory``
builds the whole :class:`Sequence` (``generate``), ``stream`` writes a ``.glb`` chunk by chunk
(``generate_to``), ``load`` only loads the models and runs the sessions once (the floor).
``transition`` times ``generate`` of one 30-frame transition in a process of its own (no other session's
spinning workers beside it): wall and CPU ms per call (medians), with an untimed pause between calls longer
than onnxruntime's spin time; ``--legacy-pools`` gives both sessions ``threads`` intra-op threads and
decodes the chunks one after the other, and the linear / rig kinds evaluate their shapes with numpy (the
runtime before issue 13), for the side-by-side comparison; ``--os-placement`` leaves the helper threads where
the OS puts them (:mod:`facemotion_runtime.helper_threads` off).
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import tempfile
import time
from pathlib import Path


def _maxrss_mb() -> float:
    """Peak RSS of this process in MB: ``VmHWM`` from /proc (``ru_maxrss`` where /proc is absent).

    ``ru_maxrss`` alone is wrong for a fresh child on Linux: it keeps the high-water mark of the
    forked parent across ``exec`` (a 900 MB benchmark parent made every child read 900 MB).
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def cold(models: str, threads: int) -> dict:
    t0 = time.perf_counter()
    import facemotion_runtime  # noqa: F401

    t1 = time.perf_counter()
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(models, threads=threads)
    t2 = time.perf_counter()
    # the sessions are lazy: create them here to split the first generate into session creation + run
    _ = fm.bundle.generator.session, fm.bundle.decoder.session
    t3 = time.perf_counter()
    seq = fm.generate(fm.labels[:2], seed=0, frames=30)
    t4 = time.perf_counter()
    return {"import_s": t1 - t0, "load_s": t2 - t1, "sessions_s": t3 - t2, "first_run_s": t4 - t3,
            "first_generate_s": t4 - t2, "cold_start_s": t4 - t0, "frames": seq.num_frames,
            "maxrss_mb": _maxrss_mb()}


def rss(models: str, threads: int, frames: int, mode: str, chunk: int | None = None) -> dict:
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(models, threads=threads)
    if chunk is not None:
        fm.decode_chunk = chunk  # frames per decoder run
    transitions = max(1, math.ceil((frames - 1) / 29))
    labels = (fm.labels * (transitions + 1))[:transitions + 1]
    t0 = time.perf_counter()
    if mode == "load":
        n = fm.generate(labels[:2], seed=0).num_frames
    elif mode == "memory":
        n = fm.generate(labels, seed=0).num_frames
    else:
        with tempfile.TemporaryDirectory() as tmp:
            path = fm.generate_to(Path(tmp) / "out.glb", labels, seed=0)
            size = path.stat().st_size
        n = transitions * 29 + 1
        return {"frames": n, "mode": mode, "seconds": time.perf_counter() - t0, "maxrss_mb": _maxrss_mb(),
                "glb_mb": size / 1e6}
    return {"frames": n, "mode": mode, "seconds": time.perf_counter() - t0, "maxrss_mb": _maxrss_mb()}


def transition(models: str, threads: int, repeats: int, legacy_pools: bool = False, pause_s: float = 0.05,
               decoder: str | None = None, warmup: int = 2, os_placement: bool = False) -> dict:
    import numpy as np
    from facemotion_runtime import FaceMotion, helper_threads

    helper_threads.KEEP_OFF_CALLER = not os_placement

    # ``decoder``: a decoder kind of bundles that declare several (s2d, linear, rig)
    fm = FaceMotion.load(models, threads=threads, **({"decoder": decoder} if decoder else {}))
    if legacy_pools:
        from facemotion_runtime.session import OnnxModel

        b = fm.bundle
        b.generator = OnnxModel(b.generator.path, None, threads, None)
        b.decoder = OnnxModel(b.decoder.path, None, threads, None, workers=1)
        if fm.decoder.kind == "s2d":
            fm.decoder.model = b.decoder  # the decoder object holds the session it was opened with
        else:
            fm.decoder.matmul = None  # the linear / rig kinds' shapes product on numpy's BLAS, as before
            if hasattr(fm.decoder, "fused"):
                fm.decoder.fused = None  # ... and the linear kind's landmark fit too
    labels = fm.labels[:2]
    for _ in range(warmup):  # untimed calls first (back-to-back: until the pool's threads have settled)
        fm.generate(labels, seed=0)
    wall, cpu = [], []
    for _ in range(repeats):
        if pause_s > 0:
            time.sleep(pause_s)  # > onnxruntime's spin time: each call starts from idle workers
        c0, t0 = time.process_time(), time.perf_counter()
        fm.generate(labels, seed=0)
        wall.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
    return {"threads": threads, "legacy_pools": legacy_pools, "repeats": repeats, "decoder": decoder, "pause_s": pause_s,
            "warmup": warmup, "os_placement": os_placement,
            "median_ms": float(np.median(wall)), "p10_ms": float(np.percentile(wall, 10)),
            "p90_ms": float(np.percentile(wall, 90)), "cpu_ms": float(np.median(cpu)), "maxrss_mb": _maxrss_mb()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("what", choices=["cold", "rss", "transition"])
    ap.add_argument("--models", required=True)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--frames", type=int, default=600)
    ap.add_argument("--mode", choices=["memory", "stream", "load"], default="stream")
    ap.add_argument("--chunk", type=int, default=None, help="frames per decoder run (FaceMotion.decode_chunk)")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--warmup", type=int, default=2, help="untimed calls before the timed ones")
    ap.add_argument("--legacy-pools", action="store_true", help="intra-op pools in both sessions (before issue 13)")
    ap.add_argument("--os-placement", action="store_true",
                    help="helper threads placed by the OS, not kept off the caller's CPU (before helper_threads)")
    ap.add_argument("--decoder", default=None, help="decoder kind (bundles with several kinds)")
    ap.add_argument("--pause-s", type=float, default=0.05,
                    help="untimed pause before each timed transition (0: back-to-back calls)")
    a = ap.parse_args(argv)
    if a.what == "transition":
        out = transition(a.models, a.threads, a.repeats, a.legacy_pools, a.pause_s, decoder=a.decoder, warmup=a.warmup,
                         os_placement=a.os_placement)
    else:
        out = cold(a.models, a.threads) if a.what == "cold" else rss(a.models, a.threads, a.frames, a.mode, a.chunk)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
