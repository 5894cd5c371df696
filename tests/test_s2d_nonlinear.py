"""training.s2d.nonlinear's data (issue 14 goal 5): what a linear decoder can and cannot reproduce."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def rig():
    from training.data.procedural import make_rig

    return make_rig()


def test_corrective_shape_is_invisible_at_the_landmarks_and_beats_a_linear_map(rig):
    from training.s2d.nonlinear import corrective_shape, fit_linear_map, pose, sample_weights

    lm = np.asarray(rig.landmarks)
    w_tr, w_te = sample_weights(rig, 300, 2.0, 0), sample_weights(rig, 80, 2.0, 1)
    hinge, corr = pose(rig, w_te, "hinge"), pose(rig, w_te, "corrective")
    np.testing.assert_allclose(corr[:, lm], hinge[:, lm], atol=1e-5)  # the landmarks cannot see it
    assert np.linalg.norm(corrective_shape(rig), axis=-1).max() == pytest.approx(4.0)
    lin = pose(rig, w_te, "linear")
    jaw = np.asarray(rig.jaw_weights) > 0.5
    assert np.linalg.norm(hinge - lin, axis=-1)[:, jaw].mean() > 0.5  # the hinge is far from its linear blend
    errs = {}
    for kind in ("linear", "hinge", "corrective"):
        y_tr, y_te = pose(rig, w_tr, kind), pose(rig, w_te, kind)
        m, c, _ = fit_linear_map(y_tr[:, lm], y_tr)
        pred = (y_te[:, lm].reshape(len(y_te), -1) @ m + c).reshape(y_te.shape)
        errs[kind] = float(np.linalg.norm(pred - y_te, axis=-1).mean())
    # landmarks see the hinge's arc, so a linear map of them still reproduces it; the combination shape not
    assert errs["linear"] < 1e-3 and errs["hinge"] < 5e-3 and errs["corrective"] > 3 * errs["hinge"]


def test_section_renders_every_variant():
    from training.s2d.nonlinear import section
    from training.s2d.report_md import NONLINEAR_MARK, splice

    r = {"mm": 0.1, "jaw_mm": 0.2, "cheek_mm": 0.3}
    res = {"rig": "ours", "train_frames": 10, "test_frames": 5, "shapes": ["jawOpen", "a"], "results": {
        "hinge": {"jaw": "hinge", "jaw_open_max": 1.0, "nonlinear_part_mm": 0.5, "linear_map": r,
                  "s2d_8ep": {**r, "minutes": 3}, "s2d_24ep_stopped": {**r, "epochs": 24, "epochs_run": 5}}}}
    text = section(res)
    assert "S2D-Dec 24 ep" in text and "stopped after 5 of 24 epochs" in text and "`hinge`" in text
    assert splice(splice("# x\n## Details\n", text, NONLINEAR_MARK), text, NONLINEAR_MARK).count(NONLINEAR_MARK[0]) == 1


@pytest.mark.slow
def test_torchrun_two_processes_then_a_rerun_resumes_instead_of_retraining(tmp_path):
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{root / 'runtime'}", "OMP_NUM_THREADS": "1",
           "FACEMOTION_CACHE": str(tmp_path / "cache")}
    out, md = tmp_path / "nl.json", tmp_path / "s2d.md"
    args = ["-m", "training.s2d.nonlinear", "--frames", "40", "--test", "10", "--epochs", "2",
            "--variants", "linear-wide", "--out", str(out), "--markdown", str(md)]
    ddp = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *args]
    res = subprocess.run(ddp, cwd=root, env=env, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    entry = json.loads(out.read_text())["results"]["linear-wide"]["s2d_2ep"]
    assert entry["processes"] == 2 and [e for e, _ in entry["val_curve"]] == [1, 2]
    assert entry["val_curve"][1][1] < entry["val_curve"][0][1]  # it learns
    log = (tmp_path / "cache" / "s2d_nonlinear" / "linear-wide-2ep-s0" / "train.log").read_text()
    assert log.count("world 2") == 1 and log.count("\nepoch ") == 2  # rank 0 alone writes
    assert "torchrun --nproc_per_node 2 -m training.s2d.nonlinear" in md.read_text()
    # a run stopped after training (entry missing) resumes from last.pt: scored again, not retrained
    doc = json.loads(out.read_text())
    del doc["results"]["linear-wide"]["s2d_2ep"]
    out.write_text(json.dumps(doc))
    res = subprocess.run([sys.executable, *args], cwd=root, env=env, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr[-3000:]
    again = json.loads(out.read_text())["results"]["linear-wide"]["s2d_2ep"]
    assert again["mm"] == entry["mm"] and again["val_curve"] == entry["val_curve"]
    assert (tmp_path / "cache" / "s2d_nonlinear" / "linear-wide-2ep-s0" / "train.log").read_text() == log
