"""The page in headless Chromium against the numpy runtime: parity and time per 30-frame transition.

    python -m benchmarks.web [--runs 7] [--out docs/results/web.json] [--screenshot docs/img/web_page.png]

One run, one machine: the site is built and served (cross-origin isolated), the page generates
``neutral -> mouth_open`` on the latent vectors numpy drew (seed 0) and the largest differences from
:class:`~facemotion_runtime.FaceMotion` are recorded (``landmark_max_abs_mm``, ``dense_max_abs_mm``, and the
ARKit weights'); then the time of one 30-frame transition (generator, SRVF, ARKit weights, dense frames)
is the median over ``--runs`` seeds in the page (``page_transition_ms``: dense frames by ``decode.onnx``
in onnxruntime-web; ``page_transition_ms_js_decode``: the same product in JavaScript) and in Python
(``python_transition_ms``: ``FaceMotion.generate``, the same work, measured before and after the page in
the same run). The result is written by this script only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.api import FaceMotion

from benchmarks import web_page
from benchmarks.machine import machine_info

OUT = Path("docs/results/web.json")


def python_times(fm: FaceMotion, runs: int) -> list[float]:
    """Wall ms of ``FaceMotion.generate`` of one 30-frame transition (one warm-up first)."""
    fm.generate(web_page.LABELS, seed=0, frames=30)
    out = []
    for i in range(runs):
        t = time.perf_counter()
        fm.generate(web_page.LABELS, seed=i, frames=30)
        out.append((time.perf_counter() - t) * 1e3)
    return out


def chromium_version() -> str:
    try:
        return subprocess.run([web_page.CHROMIUM, "--version"], capture_output=True, text=True,
                              timeout=60).stdout.strip()
    except OSError:
        return "unknown"


def measure(runs: int = 7, screenshot: Path | None = None) -> dict:
    why = web_page.missing_tools()
    if why:
        raise SystemExit(f"benchmarks.web: {why}")
    fm = FaceMotion.load()
    job, z = web_page.parity_job(fm)
    job["timing_runs"] = runs
    py = python_times(fm, runs)
    with web_page.temp_workdir() as work:
        if screenshot is not None:
            job.update(shots_dir=work, shot_frames=[15], page_shot=str(Path(screenshot).resolve()))
            Path(screenshot).parent.mkdir(parents=True, exist_ok=True)
        result = web_page.run_page(job, work)
    py += python_times(fm, runs)
    if result["errors"]:
        raise SystemExit(f"benchmarks.web: the page reported errors: {result['errors'][:3]}")
    diff = web_page.compare(web_page.page_arrays(result["generated"], len(fm.face.vertices)),
                            web_page.python_reference(fm, z))
    t = result["timings_ms"]
    return {
        "command": "python -m benchmarks.web " + " ".join(sys.argv[1:]),
        "transition": "neutral -> mouth_open, 30 frames, seed 0 noise drawn by numpy and handed to the page",
        **diff,
        "page_transition_ms": float(np.median(t["onnx"]["total"])),
        "page_transition_ms_js_decode": float(np.median(t["js"]["total"])),
        "python_transition_ms": float(np.median(py)),
        "page_stage_ms_median": {k: float(np.median([d[k] for d in t["onnx"]["detail"]]))
                                 for k in ("generator", "srvf", "weights", "vertices")},
        "runs": runs, "page_runs_ms": t["onnx"]["total"], "python_runs_ms": py,
        "decoder": fm.decoder.kind, "page_cross_origin_isolated": result["crossOriginIsolated"],
        "page_threads": result["threads"], "python_threads": fm.bundle.threads,
        "browser": chromium_version() + " (headless, --disable-gpu: WebGL by SwiftShader)",
        "machine": machine_info(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.web", description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--screenshot", type=Path, default=None, help="also save a screenshot of the page (.png)")
    args = ap.parse_args(argv)
    res = measure(args.runs, args.screenshot)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out) as tmp:
        Path(tmp).write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps({k: v for k, v in res.items() if not isinstance(v, (dict, list))}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
