"""What ``import`` and ``FaceMotion.load`` pull in (cold start), and that the decode chunk changes runs, not results."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from _standins import cached_models
from conftest import REPO


def test_import_and_load_stay_light(tmp_path_factory):
    models = cached_models(tmp_path_factory)
    code = ("import sys, json, facemotion_runtime as f\n"
            "a = sorted(m for m in ('trimesh', 'onnxruntime', 'scipy') if m in sys.modules)\n"
            f"fm = f.FaceMotion.load({str(models)!r})\n"
            "b = sorted(m for m in ('trimesh', 'onnxruntime', 'scipy') if m in sys.modules)\n"
            "print(json.dumps([a, b, len(fm.face.vertices)]))\n")
    env = {"PYTHONPATH": f"{REPO}:{REPO / 'runtime'}", "PATH": "/usr/bin:/bin"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    after_import, after_load, n = json.loads(out.stdout.strip().splitlines()[-1])
    assert after_import == [] and after_load == [] and n > 0


def test_decode_chunk_changes_runs_not_results(tmp_path_factory):
    """Frames per decoder run only split the work: the vertices are identical for any chunk size."""
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(cached_models(tmp_path_factory), threads=1)
    calls = []
    run = fm.bundle.decoder.run
    fm.bundle.decoder.run = lambda out, feeds: calls.append(len(feeds["landmark_displacement"])) or run(out, feeds)
    results = {}
    for chunk in (1, 4, 7, 64):
        calls.clear()
        fm.decode_chunk = chunk
        results[chunk] = fm.generate(["neutral", "high_smile", "neutral"], seed=3)  # 59 frames
        assert sum(calls) == 59 and max(calls) == min(chunk, 59) and len(calls) == -(-59 // chunk)
    for chunk, seq in results.items():
        np.testing.assert_array_equal(seq.vertices, results[1].vertices, err_msg=f"decode_chunk {chunk}")
        assert seq.labels == results[1].labels
