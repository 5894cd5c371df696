"""The S2D-Dec evaluation: protocols, the talking-track transfer set, and a quick end-to-end run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from training.s2d import protocols as P
from training.toy import toy_data


def test_folds_partition_labels_and_subjects():
    data = toy_data(subjects=8, labels=6, frames=6, subdivisions=2)
    expr = P.expression_folds(data, 3)
    tested = [lab for sp in expr for lab in sp.test.labels]
    assert sorted(tested) == data.labels  # every label tested exactly once
    for sp in expr:
        assert not set(sp.train.labels) & set(sp.test.labels)
        assert sp.train.subjects == sp.test.subjects == data.subjects
    ident = P.identity_folds(data, 4)
    assert sorted(s for sp in ident for s in sp.test.subjects) == data.subjects
    for sp in ident:
        assert not set(sp.train.subjects) & set(sp.test.subjects) and len(sp.test.subjects) == 2
    hold = P.identity_holdout(data, 10)  # capped: at least one subject trains
    assert len(hold.test.subjects) == 7 and len(hold.train.subjects) == 1


@pytest.mark.slow
def test_quick_toy_run_writes_tables_figures_and_json(tmp_path):
    from training.s2d.evaluate import main

    # ~30 s of CPU (minutes of wall time on a heavily shared machine, so no wall-clock assertion)
    assert main(["--quick", "--toy", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "results" / "s2d.json").read_text())
    assert list(res) == ["ours"]
    for proto in ("expression", "identity", "expression_holdout", "identity_holdout", "cross", "cross_reverse"):
        table = res["ours"][proto]
        assert set(table) == {"S2D-Dec", "PCA-38", "PCA-220", "DL-3DMM", "Neural3DMM"}
        for v in table.values():
            assert np.isfinite(v["mean_mm"]) and v["mean_mm"] > 0 and v["std_mm"] > 0 and v["frames"] > 0
    assert set(res["ours"]["ablation"]) == {"L_dr only", "L_dr + L_pr (no weights)", "L_dr + L_pr (weighted)",
                                            "L_dr + L_pr (weighted), constant lr (paper)",
                                            "L_dr + L_pr (weighted), 3x the epochs"} | {
        f"{m} (same fold, for reference)" for m in ("PCA-38", "PCA-220", "DL-3DMM", "Neural3DMM")}
    assert res["ours"]["ablation"]["PCA-38 (same fold, for reference)"]["frames"] == \
        res["ours"]["ablation"]["L_dr only"]["frames"]
    md = (tmp_path / "s2d.md").read_text()
    assert "Table 1" in md and "Table 3" in md and "Table 4" in md and "python -m training.s2d.evaluate" in md
    for kind in ("cumulative", "heatmap"):
        png = tmp_path / "img" / f"s2d_{kind}_ours.png"
        assert png.is_file() and 5_000 < png.stat().st_size < 300_000
        assert f"img/s2d_{kind}_ours.png" in md


def test_results_are_cached_per_split_and_method_and_keyed_by_settings():
    from training.s2d.baselines import PCA3DMM
    from training.s2d.evaluate import run_splits

    data = toy_data(subjects=6, labels=4, frames=6, subdivisions=2)
    splits = P.identity_folds(data, 3)
    fits = []

    class Counted(PCA3DMM):
        def fit(self, train):
            fits.append(train.subjects)
            return super().fit(train)

    facs = {"PCA": lambda: Counted(4)}
    first, info1 = run_splits(splits[:2], facs, "t", {"PCA": {"k": 4}})
    assert len(fits) == 2 and info1["cached"] == 0
    again, info2 = run_splits(splits, facs, "t", {"PCA": {"k": 4}})  # one more fold: only it is fitted
    assert len(fits) == 3 and info2["cached"] == 2 and fits[-1] == splits[2].train.subjects
    assert again["PCA"].count > first["PCA"].count
    assert info2["first"]["PCA"].total == info1["first"]["PCA"].total
    run_splits(splits[:1], facs, "t", {"PCA": {"k": 5}})  # other settings: fitted again
    assert len(fits) == 4
    from training.s2d.frames import frame_set

    extra = {"other": frame_set(splits[2].test)}  # an extra test set: its own cache entry, scored once
    _, info3 = run_splits(splits[:1], facs, "t", {"PCA": {"k": 4}}, also=extra)
    assert len(fits) == 5 and info3["also"]["other"]["PCA"].frames == len(extra["other"])
    _, info4 = run_splits(splits[:1], facs, "t", {"PCA": {"k": 4}}, also=extra)
    assert len(fits) == 5 and info4["also"]["other"]["PCA"].total == info3["also"]["other"]["PCA"].total


def _procedural_rig():
    try:
        from training.data.synth.presets import get_rig

        return get_rig("ours")
    except Exception as exc:  # the procedural rig is built by another module
        pytest.skip(f"procedural rig unavailable: {exc}")


def test_talking_track_moves_only_mouth_shapes_and_transfers_landmarks():
    from training.s2d.talking import TALK_SHAPES, talking_weights, transfer_set

    rig = _procedural_rig()
    w = talking_weights(rig, frames=90)
    used = {rig.shape_names[i] for i in np.flatnonzero(np.abs(w).sum(0) > 0)}
    assert used and all(any(u.startswith(t) for t in TALK_SHAPES) for u in used)
    assert w.std(0).max() > 0.05 and w.min() >= 0 and w.max() <= 1
    fs = transfer_set(rig, source=900, targets=(901, 902), frames=40)
    assert fs.dense.shape == (80, rig.num_vertices, 3) and fs.landmark.shape == (80, 68, 3)
    np.testing.assert_array_equal(fs.landmark[:40], fs.landmark[40:])  # the source's track, for both
    truth_lm = fs.dense[:, rig.landmarks]
    gap = np.linalg.norm(truth_lm - fs.landmark, axis=-1).mean()
    motion = np.linalg.norm(fs.landmark, axis=-1).mean()
    assert 0 < gap < motion  # different faces move differently, but alike


@pytest.mark.slow
def test_quick_run_on_the_synthesiser(tmp_path):
    from training.s2d.evaluate import main

    _procedural_rig()
    assert main(["--quick", "--out", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "results" / "s2d.json").read_text())
    assert set(res["ours"]["transfer"]) == {"S2D-Dec", "PCA-38", "PCA-220", "DL-3DMM", "Neural3DMM"}
