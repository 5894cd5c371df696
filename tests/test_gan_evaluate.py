"""The Motion3DGAN evaluation: metric helpers on known inputs, and the --quick end-to-end run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from _standins import LABELS, StandInGenerator, cached_models, prototypes
from facemotion_runtime import FaceMotion
from facemotion_runtime.normalise import normalise

from training.gan import metrics
from training.gan.evaldata import sequences, synthetic_data
from training.gan.evaluate import composed_tracks, eval_pairs, main, onnx_generator, pair_tracks
from training.gan.generate import torch_callable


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
    long = sequences(13, transitions=10)
    assert all(len(s) == 11 and all(x != y for x, y in zip(s[:-1], s[1:])) for s in long)


def test_synthetic_composed_ground_truth_chains():
    data = synthetic_data()
    assert len(data.composed) == len(data.composed_long) == 5
    for c in data.composed + data.composed_long:
        assert c.track.shape == (1 + 29 * (len(c.labels) - 1), 68, 3)
        # transitions chain: the start of each is the end of the previous (no jump at the seams)
        steps = np.linalg.norm(np.diff(c.track, axis=0), axis=-1).mean(-1)
        assert steps[29] < 5 * np.median(steps) + 1e-9
    assert not set(data.train.subject) & set(data.test.subject)


def test_evaluation_tracks_are_facemotion_landmark_tracks(tmp_path_factory):
    """What the evaluation scores is what FaceMotion gives for the same generator file and seed."""
    models = cached_models(tmp_path_factory)  # a tiny generator exported to ONNX, in a models folder
    fm = FaceMotion.load(models, threads=1)
    gen = onnx_generator(models / "generator.onnx")  # how evaluate opens an exported generator
    lm = fm.face.vertices[fm.landmark_indices]
    ref = normalise(lm).shape  # evaluate plays generated motions on a normalised reference face
    protos = prototypes()
    for i, (a, b) in enumerate([(1, 3), (0, 10), (4, 0)]):
        want, _ = fm.landmark_track([LABELS[a], LABELS[b]], seed=100 + i, neutral_landmarks=ref)
        np.testing.assert_array_equal(pair_tracks(gen, ref, LABELS, protos, a, b, 100 + i, 1)[0], want)
        batch = pair_tracks(gen, ref, LABELS, protos, a, b, 100 + i, 8)  # the 8 samples of one generator call
        np.testing.assert_allclose(batch[0], want, atol=1e-6)
    seq = (3, 10, 0, 6)  # through a transition into neutral (anchored)
    want, _ = fm.landmark_track([LABELS[x] for x in seq], seed=9)
    np.testing.assert_array_equal(composed_tracks(gen, lm, LABELS, protos, seq, 9, 1)[0], want)
    np.testing.assert_allclose(composed_tracks(gen, lm, LABELS, protos, seq, 9, 5)[0], want, atol=1e-4)
    # the torch module the ONNX file was exported from, through the same numpy path (float32 kernels differ)
    torch_gen = torch_callable(StandInGenerator(seed=0).eval())
    np.testing.assert_allclose(composed_tracks(torch_gen, lm, LABELS, protos, seq, 9, 1)[0], want, atol=1e-4)


@pytest.mark.slow
def test_quick_evaluation_end_to_end(tmp_path):
    md, js, img = tmp_path / "gan.md", tmp_path / "gan.json", tmp_path / "img"
    main(["--quick", "--runs", str(tmp_path / "runs"), "--md", str(md), "--json", str(js), "--img-dir", str(img)])
    rec = json.loads(js.read_text())["synthetic"]
    assert set(rec) == {"classification_real_test", "specificity_real_mm", "diversity_real_mm", "onnx_runtime",
                        "torch_checkpoint", "diversity_ratio", "specificity_ratio", "classification_mean",
                        "composed_ratio_3", "composed_ratio_10", "composed_ratio_10_last_to_second", "checkpoint",
                        "anchor_apex", "specificity_training_replay_mm", "specificity_training_replay_ratio",
                        "specificity_ratio_vs_training_replay", "specificity_frame0_floor_mm",
                        "composed_ratio_10_last3_to_first3", "composed_slope_10", "composed_ratio_10_vs_alone",
                        "composed_to_alone_slope_10", "composed_to_alone_10_last_to_second"}
    for path in ("onnx_runtime", "torch_checkpoint"):
        res = rec[path]
        assert set(res) == {"classification_mean", "specificity_mean_mm", "composed_error_by_transition_mm",
                            "composed_long_error_by_transition_mm", "composed_long_alone_error_by_transition_mm",
                            "diversity_mm"}
        assert 0.0 <= res["classification_mean"] <= 1.0 and len(res["composed_error_by_transition_mm"]) == 3
        assert len(res["composed_long_error_by_transition_mm"]) == 10
        assert all(np.isfinite(v) and v >= 0 for k, v in res.items() if k.endswith("_mm") and not isinstance(v, list))
    # the goal numbers are the runtime path's ratios
    run = rec["onnx_runtime"]
    assert rec["diversity_ratio"] == pytest.approx(run["diversity_mm"] / rec["diversity_real_mm"])
    assert rec["specificity_ratio"] == pytest.approx(run["specificity_mean_mm"] / rec["specificity_real_mm"])
    assert rec["classification_mean"] == run["classification_mean"]
    long = run["composed_long_error_by_transition_mm"]
    assert rec["composed_ratio_10"] == pytest.approx(long[-1] / long[0])
    assert rec["composed_ratio_10_last_to_second"] == pytest.approx(long[-1] / long[1])
    alone = run["composed_long_alone_error_by_transition_mm"]
    assert alone[0] == pytest.approx(long[0], rel=1e-6)  # the first transition starts on the truth either way
    assert rec["composed_ratio_10_vs_alone"] == pytest.approx(long[-1] / alone[-1])
    assert rec["composed_to_alone_10_last_to_second"] == pytest.approx((long[-1] / alone[-1]) / (long[1] / alone[1]))
    assert rec["specificity_ratio_vs_training_replay"] == pytest.approx(
        run["specificity_mean_mm"] / rec["specificity_training_replay_mm"])
    # the ONNX export and its checkpoint score alike through the same numpy composition
    for k in ("specificity_mean_mm", "diversity_mm"):
        assert rec["onnx_runtime"][k] == pytest.approx(rec["torch_checkpoint"][k], rel=1e-4)
    assert (img / "gan_specificity_synthetic.png").is_file() and (img / "gan_composed_synthetic.png").is_file()
    assert "Quick run" in md.read_text() and (tmp_path / "runs" / "synthetic" / "final.pt").is_file()
    assert "ONNX export via the runtime" in md.read_text() and (tmp_path / "runs" / "synthetic" / "generator.onnx").is_file()
