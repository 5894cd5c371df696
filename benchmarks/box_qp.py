"""The ARKit weights' bounded solve on the bundled default's own problems, against the step it replaced.

    python -m benchmarks.box_qp [--models models] [--transitions 40] [--repeats 7]

Records the box QPs (``BoxQP.solve`` inputs: the dense solver's normal equations and right-hand sides) of
``transitions`` random 30-frame transitions of ``FaceMotion.generate`` (1 thread), then times, interleaved,
per problem:

* ``box_qp``: :class:`facemotion_runtime.arkit_solve.BoxQP` as the runtime keeps it (built once per solver):
  each active-set step solves the smaller of a frame's free-variable system and its fixed set's multipliers'
  system (at most ``S / 2`` unknowns);
* ``one_system_per_frame`` (the baseline, the solver before issue 13's last stop): the same active-set
  iteration (``BoxQP.solve`` with another step, :class:`OneSystemPerFrame`), each step one ``S``-sized system
  per frame with identity rows and columns at the fixed variables.

Reports the median ms per 30-frame solve, the ratio, and the largest difference of the weights. Writes
``docs/results/box_qp.json`` (with the machine and the command).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
from facemotion_runtime.arkit_solve import BoxQP

REPO = Path(__file__).resolve().parents[1]


class OneSystemPerFrame(BoxQP):
    """The solver before: :class:`BoxQP`'s active-set iteration with one ``S x S`` system per frame and step,
    the fixed variables as identity rows and columns."""

    def _fixed_step(self, c: np.ndarray, fixed: np.ndarray, bound: np.ndarray) -> np.ndarray:
        diag = np.arange(self.num_unknowns)
        mats = np.where(fixed[:, :, None] | fixed[:, None, :], 0.0, self.g[None])
        mats[:, diag, diag] += fixed
        rhs = np.where(fixed, bound, c - bound @ self.g)
        return np.linalg.solve(mats, rhs[..., None])[..., 0]


def one_system_per_frame(gram: np.ndarray, c: np.ndarray, lo: float = 0.0, hi: float = 1.0) -> np.ndarray:
    """The baseline on one problem."""
    return OneSystemPerFrame(gram).solve(c, lo, hi)


def record(models: Path, transitions: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray, float, float]]:
    """``(gram, c, lo, hi)`` of every box QP the runtime solves in ``transitions`` random transitions."""
    from facemotion_runtime import FaceMotion

    problems = []
    real = BoxQP.solve

    def recording(self, c, lo=0.0, hi=1.0, *args, **kwargs):
        problems.append((self.g * self.scale[:, None] * self.scale[None, :], np.array(c, np.float64), lo, hi))
        return real(self, c, lo, hi, *args, **kwargs)

    fm = FaceMotion.load(models, threads=1)
    rng = np.random.default_rng(seed)
    BoxQP.solve = recording
    try:
        for i in range(transitions):
            a, b = rng.choice(len(fm.labels), 2, replace=False)
            fm.generate([fm.labels[a], fm.labels[b]], seed=i, frames=30)
    finally:
        BoxQP.solve = real
    if not problems:
        raise SystemExit(f"{models}: the default decoder solves no ARKit weights (no rig)")
    return problems


def measure(models: Path, transitions: int, repeats: int) -> dict:
    from .timing import threads as thread_limit

    problems = record(models, transitions)
    solvers = [BoxQP(g) for g, *_ in problems]  # the runtime builds one per solver, once; so does the baseline
    baselines = [OneSystemPerFrame(g) for g, *_ in problems]
    diff = max(float(np.abs(q.solve(c, lo, hi) - b.solve(c, lo, hi)).max())
               for q, b, (_, c, lo, hi) in zip(solvers, baselines, problems))
    cases = {k: (lambda qs=qs: [q.solve(c, lo, hi) for q, (_, c, lo, hi) in zip(qs, problems)])
             for k, qs in (("box_qp", solvers), ("one_system_per_frame", baselines))}
    times: dict[str, list[float]] = {k: [] for k in cases}
    with thread_limit(1):
        for _ in range(repeats):
            for k, fn in cases.items():
                t0 = time.perf_counter()
                fn()
                times[k].append((time.perf_counter() - t0) / len(problems) * 1e3)
    ms = {k: float(np.median(v)) for k, v in times.items()}
    return {"problems": len(problems), "frames_per_problem": int(np.median([len(c) for _, c, *_ in problems])),
            "unknowns": int(problems[0][0].shape[0]), "repeats": repeats, "ms_per_solve": ms,
            "ms_per_solve_by_repeat": times, "speedup": ms["one_system_per_frame"] / ms["box_qp"],
            "max_weight_difference": diff}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.box_qp", description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, default=REPO / "models")
    ap.add_argument("--transitions", type=int, default=40)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "box_qp.json")
    a = ap.parse_args(argv)
    from .machine import machine_info

    out = measure(a.models, a.transitions, a.repeats)
    out |= {"command": "python -m benchmarks.box_qp " + " ".join(shlex.quote(s) for s in (argv or sys.argv[1:])),
            "machine": machine_info()}
    from facemotion_runtime._atomic import atomic_path

    a.json.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(a.json) as tmp:
        tmp.write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("ms_per_solve", "speedup", "max_weight_difference")}))


if __name__ == "__main__":
    main()
