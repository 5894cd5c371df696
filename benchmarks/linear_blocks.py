"""How the bundled default's vertex blocks scale with workers: the ``linear`` kind's decode alone.

    python -m benchmarks.linear_blocks [--models models] [--rounds 5] [--calls 100]

Times :class:`facemotion_runtime.linear_fit_model.LinearFitModel` on the bundle's own shapes and spread (30
frames, back-to-back calls) with 1 and 2 workers, interleaved over ``rounds`` rounds, and each block's run
(``OnnxModel.run``) per thread. If the blocks were compute-bound, a block would take as long beside another
as alone; the ratio ``block_ms(2 workers) / block_ms(1 worker)`` is what running two at once costs each.
Writes ``docs/results/linear_blocks.json`` (with the machine and the command).
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def measure(models: Path, rounds: int, calls: int, frames: int = 30) -> dict:
    from facemotion_runtime import FaceMotion, session
    from facemotion_runtime.linear_fit_model import LinearFitModel

    fused = FaceMotion.load(models, threads=1).decoder.fused
    if fused is None:
        raise SystemExit(f"{models}: the default decoder has no linear landmark fit to time")
    shapes = np.concatenate(fused.shape_blocks, axis=1)
    spread = np.concatenate([b.T for b in fused.spread_blocks], axis=0)
    rng = np.random.default_rng(0)
    c = (rng.normal(size=(frames, fused.num_shapes)) * 0.1).astype(np.float32)
    x = rng.normal(size=(frames, fused.num_landmarks, 3)).astype(np.float32)
    base = np.zeros(shapes.shape[1], np.float32)
    runs: dict[str, list] = defaultdict(list)
    blocks: dict[str, list] = defaultdict(list)
    real_run = session.OnnxModel.run
    per_thread: dict[str, list] = defaultdict(list)

    def timed_run(self, *args, **kwargs):
        t0 = time.perf_counter()
        out = real_run(self, *args, **kwargs)
        per_thread[threading.current_thread().name].append(time.perf_counter() - t0)
        return out

    models_by_workers = {w: LinearFitModel(shapes, spread, workers=w) for w in (1, 2)}
    session.OnnxModel.run = timed_run
    try:
        for _ in range(rounds):
            for w, model in models_by_workers.items():
                for _ in range(20):
                    model(c, x, base)
                per_thread.clear()
                times = []
                for _ in range(calls):
                    t0 = time.perf_counter()
                    model(c, x, base)
                    times.append(time.perf_counter() - t0)
                runs[str(w)].append(float(np.median(times)) * 1e3)
                blocks[str(w)].append({("caller" if n == "MainThread" else "helper"): float(np.median(v)) * 1e3
                                       for n, v in per_thread.items()})
    finally:
        session.OnnxModel.run = real_run
    call = {w: float(np.median(v)) for w, v in runs.items()}
    block = {w: float(np.median([np.mean(list(b.values())) for b in v])) for w, v in blocks.items()}
    return {"frames": frames, "vertices": fused.num_vertices, "blocks_per_call": len(fused.vertices),
            "rounds": rounds, "calls": calls, "call_ms": call, "call_ms_by_round": runs,
            "block_ms": block, "block_ms_by_round": blocks, "speedup_2_workers": call["1"] / call["2"],
            "block_slowdown_beside_another": block["2"] / block["1"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.linear_blocks", description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=REPO / "models")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--calls", type=int, default=100)
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "linear_blocks.json")
    a = ap.parse_args(argv)
    out = measure(a.models, a.rounds, a.calls)
    out |= {"command": "python -m benchmarks.linear_blocks " + " ".join(shlex.quote(s) for s in (argv or sys.argv[1:])),
            "machine": f"{platform.processor() or platform.machine()}, {platform.system()}"}
    a.json.parent.mkdir(parents=True, exist_ok=True)
    a.json.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("call_ms", "block_ms", "speedup_2_workers", "block_slowdown_beside_another")}))


if __name__ == "__main__":
    main()
