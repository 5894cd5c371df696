"""``python -m benchmarks.linear_blocks``: the bundled default's vertex blocks timed with 1 and 2 workers."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.linear_blocks import main  # noqa: E402


def test_the_block_benchmark_times_every_block_of_both_worker_counts(tmp_path):
    out = tmp_path / "blocks.json"
    main(["--rounds", "1", "--calls", "3", "--json", str(out)])
    r = json.loads(out.read_text())
    assert r["blocks_per_call"] == -(-r["vertices"] // 1024) > 1
    assert set(r["call_ms"]) == {"1", "2"} and all(v > 0 for v in r["call_ms"].values())
    assert r["speedup_2_workers"] == r["call_ms"]["1"] / r["call_ms"]["2"]
    assert set(r["block_ms_by_round"]["1"][0]) == {"caller"}  # one worker: every block on the caller
    assert set(r["block_ms_by_round"]["2"][0]) <= {"caller", "helper"}
    assert r["command"].startswith("python -m benchmarks.linear_blocks")
