"""The S2D evaluation's refinements (issue 14 goals 3-4 on the tables): every method + landmark fit (and
S2D-Dec + smoothing) from the same predictions, and ``evaluate --refine`` writing only its own outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from training.s2d import refine as R
from training.s2d.frames import frame_set
from training.s2d.metrics import evaluate_method
from training.toy import toy_data


class Offset:
    """A stand-in decoder: the truth plus a fixed 1 mm shift of every vertex plus vertex-wise jitter."""

    def __init__(self, fs, jitter_mm: float = 0.0):
        self.fs, self.jitter = fs, jitter_mm
        self.noise = np.random.default_rng(0).normal(size=fs.dense.shape[1:]).astype(np.float32)

    def predict(self, lm_disp, neutrals=None):
        rows = [int(np.flatnonzero((self.fs.landmark == x).all(axis=(1, 2)))[0]) for x in lm_disp]
        return self.fs.dense[rows] + np.float32(1.0) + np.float32(self.jitter) * self.noise


@pytest.fixture(scope="module")
def data():
    return toy_data(3, 3, 10)


def test_landmark_fit_reaches_the_landmarks_from_the_same_predictions(data):
    fs = frame_set(data)
    method = Offset(fs)
    out = R.score(method, "PCA-38", fs, None, R.build_refiner(data))
    assert set(out) == {R.BEFORE, R.FIT}  # only S2D-Dec is smoothed
    before, fit = out[R.BEFORE].summary(), out[R.FIT].summary()
    assert before["mean_mm"] == pytest.approx(evaluate_method(method, fs).mean, abs=1e-4)  # same predictions
    assert before["landmark_residual_max_mm"] == pytest.approx(np.sqrt(3.0), rel=1e-3)
    assert fit["landmark_residual_max_mm"] < 0.05  # goal 3's bound
    assert fit["mean_mm"] < 0.8 * before["mean_mm"]  # the shift is pulled back around every landmark
    assert before["frames"] == fit["frames"] == len(fs)


def test_smoothing_lowers_the_roughness_of_a_jittery_s2d_field(data):
    fs = frame_set(data)
    out = R.score(Offset(fs, jitter_mm=0.3), "S2D-Dec", fs, None, R.build_refiner(data))
    assert set(out) == {R.BEFORE, R.FIT, R.SMOOTH_FIT}
    rough = {k: v.roughness_ratio for k, v in out.items()}
    assert rough[R.BEFORE] > 1.5 and rough[R.SMOOTH_FIT] < 0.7 * rough[R.FIT]
    assert out[R.SMOOTH_FIT].summary()["landmark_residual_max_mm"] < 0.05
    merged = out[R.FIT].merge(out[R.FIT])  # pooling over folds keeps the ratios and adds the frames
    assert merged.roughness_ratio == pytest.approx(out[R.FIT].roughness_ratio)
    assert merged.frames == 2 * len(fs)


def test_exact_decoder_stays_exact_and_clean_frames_must_match(data):
    fs = frame_set(data)

    class Exact(Offset):
        def predict(self, lm_disp, neutrals=None):
            return super().predict(lm_disp) - np.float32(1.0)

    out = R.score(Exact(fs), "S2D-Dec", fs, None, R.build_refiner(data))
    assert out[R.FIT].summary()["mean_mm"] < 1e-4
    assert out[R.BEFORE].roughness_ratio == pytest.approx(1.0)
    with pytest.raises(ValueError, match="clean test frames"):
        R.score(Exact(fs), "S2D-Dec", fs, fs.subset(np.arange(3)), R.build_refiner(data))


def test_clean_synthesis_is_the_same_frames_without_the_noise():
    from training.data.synth.generate import NOISE_MM, synthesise
    from training.data.synth.presets import get_preset, get_rig

    rig, pre = get_rig("ours"), get_preset("coma-like")
    labels = ["neutral", "high_smile"]
    kw = dict(recipes={k: pre.recipes[k] for k in labels}, seed=0, frame_step=20, progress=False)
    noisy = synthesise(rig, 1, labels, **kw)
    clean = synthesise(rig, 1, labels, noise_mm=0.0, **kw)
    diff = np.concatenate([a.vertices - b.vertices for a, b in zip(noisy.takes, clean.takes)])
    assert diff.std() == pytest.approx(NOISE_MM, rel=0.05) and abs(diff.mean()) < 0.01


def test_evaluate_refine_writes_only_its_json_key_and_block(tmp_path, monkeypatch):
    from training.s2d.evaluate import main
    from training.s2d.report_md import REFINE_MARK

    monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path / "cache"))
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "s2d.json").write_text(json.dumps({"ours": {"expression": {"PCA-38": {"mean_mm": 9}}}}))
    (tmp_path / "s2d.md").write_text("# S2D\n\nTable 1 as it was\n\n## Details\n\nfolds\n")
    args = ["--quick", "--toy", "--refine", "--methods", "PCA-38", "--protocols", "expression", "--out", str(tmp_path)]
    assert main(args) == 0
    doc = json.loads((tmp_path / "results" / "s2d.json").read_text())
    assert doc["ours"] == {"expression": {"PCA-38": {"mean_mm": 9}}}  # Tables 1-4's numbers untouched
    ref = doc["refinements"]["ours"]["expression"]["PCA-38"]
    assert set(ref) == {R.BEFORE, R.FIT} and set(doc["refinements"]["ours"]) == {"expression"}
    assert ref[R.BEFORE]["landmark_residual_max_mm"] > 0.05 > ref[R.FIT]["landmark_residual_max_mm"]
    md = (tmp_path / "s2d.md").read_text()
    assert md.startswith("# S2D\n\nTable 1 as it was\n") and md.count(REFINE_MARK[0]) == 1
    assert md.index(REFINE_MARK[1]) < md.index("## Details") and "| PCA-38 | + landmark fit |" in md
