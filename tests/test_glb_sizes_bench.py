"""benchmarks.glb_sizes on stand-in models: the dict the ARKit measurement script reads, with real numbers."""

from __future__ import annotations

from _standins import cached_models

from benchmarks.glb_sizes import measure_glb_sizes


def test_measure_glb_sizes_rows(tmp_path_factory):
    result = measure_glb_sizes((12, 60), models=cached_models(tmp_path_factory), per_transition=8)
    assert [r["frames"] for r in result["rows"]] == [12, 60]
    for r in result["rows"]:
        for k in ("compact", "compact_q"):
            assert r[f"{k}_max_error_mm"] <= 0.05
            assert 1 <= r[f"{k}_rank"] <= r["frames"]
            assert r[f"{k}_bytes"] <= r["compact_worst_case_estimate_bytes"] + 200 * r["frames"] + 4000
            assert r[f"{k}_ratio"] == r["today_bytes"] / r[f"{k}_bytes"]
            v = r[f"{k}_validator"]
            assert v is None or (v["errors"] == 0 and v["warnings"] == 0), v
    assert result["rows"][1]["compact_ratio"] > result["rows"][0]["compact_ratio"]  # gains grow with length
