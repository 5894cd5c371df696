"""The Motion3DGAN evaluation: metric helpers on known inputs, and the --quick end-to-end run."""

from __future__ import annotations

import json

import numpy as np
import pytest

from training.gan import metrics
from training.gan.evaldata import sequences, synthetic_data
from training.gan.evaluate import eval_pairs, main


def test_metrics_on_known_tracks():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(3, 5, 68, 3))
    shifted = a + np.array([0.0, 0.0, 2.0])  # every landmark 2 units away
    d = metrics.frame_distances(a, shifted)
    np.testing.assert_allclose(np.diagonal(d, axis1=0, axis2=1).T, 2.0)
    np.testing.assert_allclose(metrics.nearest_curves(a, shifted), 2.0)
    pool = np.concatenate([a, shifted])
    near = metrics.nearest_curves(pool, pool, exclude_self=True)
    assert np.all(near <= 2.0 + 1e-12) and np.all(near > 0)
    np.testing.assert_allclose(metrics.mean_pairwise(np.stack([a[0], a[0] + [0, 1.0, 0]])), 1.0)
    assert np.isnan(metrics.mean_pairwise(a[:1]))


def test_pairs_and_sequences_are_fixed_and_valid():
    pairs = eval_pairs(13)
    assert len(pairs) == 39 and all(a != b for a, b in pairs) and pairs == eval_pairs(13)
    assert sorted({a for a, _ in pairs}) == list(range(13))
    seqs = sequences(13)
    assert len(seqs) == 5 and all(len(s) == 4 and all(x != y for x, y in zip(s[:-1], s[1:])) for s in seqs)


def test_synthetic_composed_ground_truth_chains():
    data = synthetic_data()
    for c in data.composed:
        assert c.track.shape == (1 + 29 * 3, 68, 3)
        # transitions chain: the start of each is the end of the previous (no jump at the seams)
        steps = np.linalg.norm(np.diff(c.track, axis=0), axis=-1).mean(-1)
        assert steps[29] < 5 * np.median(steps) + 1e-9
    assert not set(data.train.subject) & set(data.test.subject)


@pytest.mark.slow
def test_quick_evaluation_end_to_end(tmp_path):
    md, js, img = tmp_path / "gan.md", tmp_path / "gan.json", tmp_path / "img"
    main(["--quick", "--runs", str(tmp_path / "runs"), "--md", str(md), "--json", str(js), "--img-dir", str(img)])
    res = json.loads(js.read_text())["synthetic"]
    assert set(res) == {"classification_mean", "specificity_mean_mm", "specificity_real_mm",
                        "composed_error_by_transition_mm", "diversity_mm", "diversity_real_mm"}
    assert 0.0 <= res["classification_mean"] <= 1.0 and len(res["composed_error_by_transition_mm"]) == 3
    assert all(np.isfinite(v) and v >= 0 for k, v in res.items() if k.endswith("_mm") and not isinstance(v, list))
    assert (img / "gan_specificity_synthetic.png").is_file() and (img / "gan_composed_synthetic.png").is_file()
    assert "Quick run" in md.read_text() and (tmp_path / "runs" / "synthetic" / "final.pt").is_file()
