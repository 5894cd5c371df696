"""``python -m benchmarks.box_qp``: the weights' solve against the one-system-per-frame step it replaced."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.box_qp import main, one_system_per_frame  # noqa: E402


def test_the_baseline_step_solves_the_same_problems():
    from facemotion_runtime.arkit_solve import BoxQP

    rng = np.random.default_rng(5)
    a = rng.normal(size=(90, 24)) * rng.uniform(0.1, 2.0, 24)
    gram = a.T @ a
    c = rng.uniform(-0.4, 1.3, (12, 24)) @ gram  # optima partly outside the box
    w = BoxQP(gram).solve(c)
    assert ((w <= 0) | (w >= 1)).mean() > 0.2
    assert np.abs(one_system_per_frame(gram, c) - w).max() < 1e-9


def test_the_benchmark_times_both_solvers_on_the_bundles_problems(tmp_path):
    out = tmp_path / "qp.json"
    main(["--transitions", "2", "--repeats", "1", "--json", str(out)])
    r = json.loads(out.read_text())
    assert r["problems"] >= 2 and r["frames_per_problem"] == 30 and r["unknowns"] > 40
    assert set(r["ms_per_solve"]) == {"box_qp", "one_system_per_frame"} and all(v > 0 for v in r["ms_per_solve"].values())
    assert r["speedup"] == r["ms_per_solve"]["one_system_per_frame"] / r["ms_per_solve"]["box_qp"]
    assert r["max_weight_difference"] < 1e-6
    assert r["command"].startswith("python -m benchmarks.box_qp") and r["machine"]["cpu_model"]
