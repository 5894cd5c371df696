"""GLB size and error by frame count: today's one-target-per-frame writer against the compact SVD-basis writer.

    python -m benchmarks.glb_sizes [--frames 30 300 3000] [--models DIR] [--out docs/results/glb_sizes.json]

For each frame count a label sequence is generated with the bundled models (or ``--models``), streamed
chunk by chunk into three writers at once -- :class:`~facemotion_runtime.gltf.GlbWriter` (today's),
:class:`~facemotion_runtime.compact_glb.CompactGlbWriter` (float32) and the same with
``KHR_mesh_quantization`` -- and each compact file is read back and compared with the regenerated dense
frames (largest per-vertex error over every frame, mm). :func:`measure_glb_sizes` returns the dict that
the CLI writes to ``docs/results/glb_sizes.json`` (the ARKit measurement script calls it too).
Write times are single runs on this machine (wall seconds), for orientation only.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.api import FaceMotion
from facemotion_runtime.compact_glb import CompactGlbWriter, estimate_compact_glb_bytes
from facemotion_runtime.gltf import GlbWriter
from facemotion_runtime.morph_glb import read_morph_glb

FRAME_COUNTS = (30, 300, 3000)
RESULTS = Path(__file__).resolve().parents[1] / "docs" / "results" / "glb_sizes.json"


def _labels(fm: FaceMotion, frames: int, per_transition: int) -> list[str]:
    """A label cycle long enough for ``frames`` frames (a track has k * (per_transition - 1) + 1 frames)."""
    others = [lab for lab in fm.labels if lab != "neutral"]
    k = max(1, math.ceil((frames - 1) / (per_transition - 1)))
    cycle = itertools.cycle(others) if "neutral" not in fm.labels else itertools.cycle(
        [x for lab in others for x in (lab, "neutral")])
    return ["neutral" if "neutral" in fm.labels else others[0]] + [next(cycle) for _ in range(k)]


def _chunks(fm: FaceMotion, labels: list[str], frames: int, seed: int, per_transition: int):
    """The first ``frames`` frames of the sequence, as (vertices, labels) chunks."""
    done = 0
    for c in fm.generate_chunks(labels, seed=seed, frames=per_transition):
        take = min(c.num_frames, frames - done)
        yield c.vertices[:take], c.labels[:take]
        done += take
        if done >= frames:
            return


_VALIDATE_JS = """
const fs = require('fs');
const validator = require(process.argv[1]);
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 20})
  .then((r) => { console.log(JSON.stringify({errors: r.issues.numErrors, warnings: r.issues.numWarnings})); })
  .catch((e) => { console.error(String(e)); process.exit(2); });
"""


def validate(path: Path) -> dict | None:
    """Khronos glTF validator counts (errors, warnings), or None when node / the npm package is absent."""
    root = Path(__file__).resolve().parents[1]
    dirs = [os.environ.get("GLTF_VALIDATOR_DIR", ""), str(root / ".ci" / "tools"), str(root / "tools")]
    vdir = next((Path(d) / "node_modules" / "gltf-validator" for d in dirs
                 if d and (Path(d) / "node_modules" / "gltf-validator" / "package.json").is_file()), None)
    node = shutil.which("node")
    if vdir is None or node is None:
        return None
    out = subprocess.run([node, "-e", _VALIDATE_JS, str(vdir), str(path)], capture_output=True, text=True,
                         timeout=600)
    return json.loads(out.stdout) if out.returncode == 0 else {"failed": out.stderr.strip()[-200:]}


def _compact_error_mm(path: Path, fm, labels, frames, seed, per_transition) -> float:
    g = read_morph_glb(path)
    worst, i = 0.0, 0
    for v, _ in _chunks(fm, labels, frames, seed, per_transition):
        rec = g.frames(i, i + len(v)) * 1e3
        worst = max(worst, float(np.sqrt(((rec - v) ** 2).sum(-1)).max()))
        i += len(v)
    return worst


def measure_glb_sizes(frame_counts=FRAME_COUNTS, *, models: str | os.PathLike | None = None, seed: int = 0,
                      per_transition: int = 30, tolerance_mm: float = 0.05, workdir: str | None = None,
                      progress: bool = False) -> dict:
    """Sizes (bytes) and largest per-vertex errors (mm) of the .glb writers for each frame count."""
    fm = FaceMotion.load(models)
    face = fm.neutral()
    rows = []
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        for frames in frame_counts:
            labels = _labels(fm, frames, per_transition)
            paths = {k: Path(tmp) / f"{k}_{frames}.glb" for k in ("today", "compact", "compact_q")}
            writers = {
                "today": GlbWriter(paths["today"], face.faces, base=face.vertices, fps=30.0,
                                   landmark_indices=fm.landmark_indices),
                "compact": CompactGlbWriter(paths["compact"], face.faces, base=face.vertices, fps=30.0,
                                            tolerance_mm=tolerance_mm, landmark_indices=fm.landmark_indices),
                "compact_q": CompactGlbWriter(paths["compact_q"], face.faces, base=face.vertices, fps=30.0,
                                              tolerance_mm=tolerance_mm, quantize=True,
                                              landmark_indices=fm.landmark_indices),
            }
            seconds = dict.fromkeys(writers, 0.0)
            for v, lab in _chunks(fm, labels, frames, seed, per_transition):
                for k, w in writers.items():
                    t0 = time.perf_counter()
                    w.add(v, lab)
                    seconds[k] += time.perf_counter() - t0
            for k, w in writers.items():
                t0 = time.perf_counter()
                w.close()
                seconds[k] += time.perf_counter() - t0
            sizes = {k: p.stat().st_size for k, p in paths.items()}
            row = {"frames": frames, "vertices": len(face.vertices), "today_bytes": sizes["today"]}
            for k in ("compact", "compact_q"):
                row[f"{k}_bytes"] = sizes[k]
                row[f"{k}_rank"] = writers[k].rank
                row[f"{k}_max_error_mm"] = _compact_error_mm(paths[k], fm, labels, frames, seed, per_transition)
                row[f"{k}_ratio"] = sizes["today"] / sizes[k]
                row[f"{k}_write_s"] = round(seconds[k], 3)
                row[f"{k}_validator"] = validate(paths[k])
            row["today_write_s"] = round(seconds["today"], 3)
            row["compact_worst_case_estimate_bytes"] = estimate_compact_glb_bytes(
                len(face.vertices), len(face.faces), frames)
            rows.append(row)
            if progress:
                print(json.dumps(row), flush=True)
            for p in paths.values():
                p.unlink()
    return {"command": "python -m benchmarks.glb_sizes", "models": str(models or "bundled"),
            "decoder_training_data": fm.bundle.decoder_contract.training_data, "tolerance_mm": tolerance_mm,
            "seed": seed, "frames_per_transition": per_transition, "machine": platform.processor() or platform.machine(),
            "rows": rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=list(FRAME_COUNTS))
    ap.add_argument("--models", type=Path, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    result = measure_glb_sizes(args.frames, models=args.models, seed=args.seed, progress=True)
    with atomic_path(args.out) as tmp:
        tmp.write_text(json.dumps(result, indent=1) + "\n")
    for r in result["rows"]:
        print(f"{r['frames']:5d} frames: today {r['today_bytes'] / 1e6:8.2f} MB | compact {r['compact_bytes'] / 1e6:6.2f} MB "
              f"(rank {r['compact_rank']}, {r['compact_max_error_mm']:.4f} mm, x{r['compact_ratio']:.1f}) | "
              f"quantized {r['compact_q_bytes'] / 1e6:6.2f} MB ({r['compact_q_max_error_mm']:.4f} mm, "
              f"x{r['compact_q_ratio']:.1f})")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
