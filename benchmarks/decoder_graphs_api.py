"""End-to-end API timing of decoder graphs and decode chunks, side by side (the export's choice of graph).

Builds two models folders in a temp dir from one S2D checkpoint and the shipped generator -- the decoder
exported plain and as FastS2D -- and times ``FaceMotion.generate([a, b])`` (one 30-frame transition, 1
thread) for (graph, decode chunk) pairs interleaved per repeat, plus the generator's own share. With
``--rss`` it also reports peak RSS (VmHWM) of fresh processes generating ``--rss-frames`` frames.

    python -m benchmarks.decoder_graphs_api CHECKPOINT.pt [--models models] [--repeats 15] [--rss] [--other CKPT2]

``--other`` adds a second checkpoint (e.g. a smaller decoder on the same face) as FastS2D, named "other".
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from export.export_decoder import export_decoder_checkpoint
from export.manifest import write_manifest

PAIRS = (("plain", 64), ("plain", 4), ("fast", 64), ("fast", 8), ("fast", 4), ("fast", 2), ("fast", 1))
LABELS = ["neutral", "high_smile"]


def pairs(dirs: dict[str, Path]) -> tuple[tuple[str, int], ...]:
    """The (graph, decode chunk) pairs timed for these folders."""
    return PAIRS + ((("other", 8), ("other", 4), ("other", 2)) if "other" in dirs else ())


def build_dirs(checkpoint: Path, models: Path, work: Path, other: Path | None = None) -> dict[str, Path]:
    """``{"plain": dir, "fast": dir[, "other": dir]}``: the shipped generator + each decoder and its face."""
    dirs = {}
    todo = [("plain", checkpoint, False), ("fast", checkpoint, True)] + ([("other", other, True)] if other else [])
    for name, ckpt, fast in todo:
        d = work / name
        d.mkdir(parents=True, exist_ok=True)
        shutil.copy(models / "generator.onnx", d / "generator.onnx")
        export_decoder_checkpoint(ckpt, d / "decoder.onnx", face=d / "face.ply", fast=fast)
        write_manifest(d)
        dirs[name] = d
    return dirs


def _timed(repeats_out: list, fn, *args, **kwargs) -> None:
    w0, c0 = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    repeats_out.append(((time.perf_counter() - w0) * 1e3, (time.process_time() - c0) * 1e3))


def time_api(dirs: dict[str, Path], repeats: int) -> dict:
    """Median (wall ms, CPU ms) per (graph, decode chunk), and of the generator run alone."""
    import numpy as np
    from facemotion_runtime import FaceMotion

    fms = {name: FaceMotion.load(d, threads=1) for name, d in dirs.items()}
    for fm in fms.values():
        fm.generate(LABELS, seed=0)  # sessions + first run
    times: dict = {}
    gen = fms["fast"].bundle.generator
    feeds = {"z": np.zeros((1, 128), np.float32), "start": np.zeros(1, np.int64), "end": np.ones(1, np.int64)}
    for r in range(repeats):
        for graph, chunk in pairs(dirs):
            fm = fms[graph]
            fm.decode_chunk = chunk
            _timed(times.setdefault(f"{graph} chunk {chunk}", []), fm.generate, LABELS, seed=r)
        _timed(times.setdefault("generator run", []), gen.run, None, feeds)
    return {k: (statistics.median(w for w, _ in v), statistics.median(c for _, c in v)) for k, v in times.items()}


RSS_CODE = """
import sys, time
from facemotion_runtime import FaceMotion
fm = FaceMotion.load(sys.argv[1], threads=1)
fm.decode_chunk = int(sys.argv[2])
n = int(sys.argv[3])
fm.generate_to(sys.argv[4], ["neutral", "high_smile"] * (n // 58 + 1), seed=0) if n > 30 else fm.generate(["neutral", "high_smile"], seed=0)
print([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1])
"""


def peak_rss(dirs: dict[str, Path], frames: int, work: Path) -> dict:
    """VmHWM MB of a fresh process per (graph, decode chunk) generating ``frames`` frames to a .glb."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    out = {}
    for graph, chunk in pairs(dirs):
        glb = work / f"{graph}{chunk}.glb"
        res = subprocess.run([sys.executable, "-c", RSS_CODE, str(dirs[graph]), str(chunk), str(frames), str(glb)],
                             capture_output=True, text=True, env=env, check=True)
        out[f"{graph} chunk {chunk}"] = int(res.stdout.split()[-1]) / 1024
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[1] / "models")
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--rss", action="store_true")
    ap.add_argument("--other", type=Path, default=None, help="a second S2D checkpoint, timed as FastS2D")
    ap.add_argument("--rss-frames", type=int, default=610)
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="fm_runtime_bench_"))
    dirs = build_dirs(args.checkpoint, args.models, work, args.other)
    res = {"api_transition_ms_wall_cpu": time_api(dirs, args.repeats)}
    if args.rss:
        res[f"peak_rss_mb_generate_to_glb_{args.rss_frames}_frames"] = peak_rss(dirs, args.rss_frames, work)
        res["peak_rss_mb_one_transition"] = peak_rss(dirs, 30, work)
    print(json.dumps(res, indent=1))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
