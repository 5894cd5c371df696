"""Smoke test of the performance benchmark: ``python -m benchmarks.run --quick`` end to end.

It runs on whatever models exist (the shipped ones, else stand-ins built in the cache), on 1 thread,
writes to a temporary folder (never docs/), and the results must be complete and self-consistent.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
ICT = ROOT.parent / "shared" / "data" / "ict-face"


@pytest.mark.slow
def test_quick_benchmark_writes_complete_results(tmp_path):
    if not (ROOT / "models" / "manifest.json").is_file() and not (ICT / "neutral.obj").is_file():
        pytest.skip("neither shipped models nor ../shared/data/ict-face (for stand-in models) are present")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), str(ROOT / "runtime")]))
    env.setdefault("FACEMOTION_CACHE", str(tmp_path / "cache"))
    res = subprocess.run([sys.executable, "-m", "benchmarks.run", "--quick", "--threads", "1", "--out",
                          str(tmp_path / "out")], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    r = json.loads((tmp_path / "out" / "performance.json").read_text())
    assert r["quick"] is True
    for key in ("transition_ms", "torch_eager_ms", "decoder_gflops", "sgemm_peak_gflops"):
        assert set(r[key]) == {"1"}, key
        assert r[key]["1"] > 0, key
    assert 0 < r["decoder_fraction_of_sgemm_peak"]["1"] < 2
    assert r["transition"][r["faces"][0]["name"]]["1"]["api"]["repeats"] == 3
    # the counted FLOPs agree with the model's analytic count (within the element-wise extras)
    d = r["decoder"][r["faces"][0]["name"]]
    if d["flops_per_frame_model"]:
        assert d["flops_per_frame_onnx"]["total"] == pytest.approx(d["flops_per_frame_model"], rel=0.05)
    assert 0 < r["cold_start_s"] < 60 and r["cold_start"]["first"]["frames"] == 30
    assert 30 < r["peak_rss_mb"] < 10_000
    assert [x["frames"] for x in r["rss"]["stream"]] == [30, 59]
    assert r["wheel_mb"] is None and set(r["goals"]) >= {"transition_ms_1_thread", "cold_start_s", "threads_speedup"}
    # issue 13: isolated per-process transitions, per-face times, both floors, the speed references
    main = r["faces"][0]["name"]
    iso = r["isolated"][main]
    assert set(iso) >= {"shipped", "legacy_pools"} and iso["shipped"]["1"]["cpu_ms"] > 0
    assert r["threads_speedup"] == pytest.approx(1.0)  # --threads 1: the default is measured against itself
    assert r["transition_ms_by_face"]["bundled"]["1"] == iso["shipped"]["1"]["median_ms"]
    # each face's reported graph back-to-back too, read by the *_back_to_back goals
    b2b = r["back_to_back_by_face"][main]
    assert b2b["graph"] == r["transition_ms_by_face"]["bundled"]["graph"] and b2b["1"]["pause_s"] == 0.0
    assert r["goals"]["transition_ms_1_thread_back_to_back"]["value"] == r["transition_ms_by_face"]["bundled"]["back_to_back_1"]
    for g, f in r["bandwidth_floor_fraction"].items():
        assert 0 < f < 1.5 and 0 < r["sgemm_floor_fraction"][g] < 1.5, g
    fl = r["floors"][main]["shipped"]
    assert fl["bytes_per_frame"] > 4 * 3 * r["faces"][0]["vertices"]  # at least the output is written
    peers = r["peers"][main]
    assert 0 < peers["rig_52_blendshapes"] < peers["linear_decoder"] < peers["onnx_shipped_graph"]
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["performance.json"]


def test_decode_peers_feed_the_runs_the_runtime_makes():
    """The benchmarks time the decoder on the runs ``OnnxModel.run_chunks`` makes on 1 thread: padded to a
    multiple of 8 frames for a chunk that is one (zero rows), as they are otherwise."""
    import numpy as np

    from benchmarks.peers import runtime_feeds

    x = np.random.default_rng(0).normal(size=(30, 68, 3)).astype(np.float32)
    (one,) = runtime_feeds(x, 32)
    assert one.shape == (32, 68, 3) and np.array_equal(one[:30], x) and not one[30:].any()
    assert [len(f) for f in runtime_feeds(x, 16)] == [16, 16]
    plain = runtime_feeds(x, 4)
    assert [len(f) for f in plain] == [4] * 7 + [2] and np.array_equal(np.concatenate(plain), x)
