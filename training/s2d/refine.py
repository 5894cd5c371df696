"""The decoder refinements of issue 14 on the S2D evaluation's test frames: each method "+ landmark fit",
and S2D-Dec also "+ smoothing + landmark fit", scored from the same predictions as the method itself.

Both refinements are fixed post-processes built from the training side of a split only:

* the landmark fit: ``decoded + W (target - decoded[landmarks])`` with ``W`` the screened harmonic weights
  of :mod:`training.s2d.landmark_correction` on the mean neutral of the training subjects (stored as the
  bundle ships them, float16), :data:`LENGTH_MM` long;
* the smoothing: :data:`SMOOTH` explicit steps of the uniform Laplacian
  (:meth:`facemotion_runtime.surface_smooth.MeshLaplacian.smooth`) before the fit.

Both settings are the ones the ICT bundle's build chose on its own validation frames
(:mod:`export.landmark_fit`, ``models/manifest.json``), fixed here: nothing is tuned on a test fold.
Per variant :class:`RefinedStats` pools over folds the error (:class:`~training.s2d.metrics.ErrorStats`),
the landmark residual (max and mean of ``|decoded[landmarks] - target|``) and the roughness
(``mean |L d| / mean |d|`` over the truth's moving vertices) of the decoded and of the true fields. The
truth's roughness is taken on a *clean* copy of the test frames (the same synthesised weights without the
synthesiser's 0.05 mm vertex noise, :func:`clean_set`), which would otherwise dominate it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from facemotion_runtime.landmark_fit import LandmarkFit
from facemotion_runtime.surface_smooth import MeshLaplacian

from training.data.dataset import FaceData

from .landmark_correction import correction_weights, stored
from .metrics import ErrorStats

LENGTH_MM = 16.0
SMOOTH = (1, 1.0)  # (iterations, step)
BEFORE, FIT, SMOOTH_FIT = "as trained", "+ landmark fit", "+ smoothing + landmark fit"
SMOOTHED = ("S2D-Dec",)  # the methods whose fields are also smoothed (the bundle smooths the s2d kind only)
MOVING_MM = 0.1


def settings() -> dict:
    """What the refinements depend on (part of the result cache's key)."""
    return {"length_mm": LENGTH_MM, "smooth": list(SMOOTH), "smoothed": list(SMOOTHED)}


@dataclass
class Refiner:
    """The landmark fit and the Laplacian of one training split's face."""

    fit: LandmarkFit
    lap: MeshLaplacian


def build_refiner(train: FaceData) -> Refiner:
    """The refinements of a split, from its training subjects' mean neutral, faces and landmarks."""
    lm = np.asarray(train.landmarks, np.int64)
    template = np.mean([train.neutrals[s] for s in train.subjects], axis=0)
    w = stored(correction_weights(template, train.faces, lm, LENGTH_MM))
    return Refiner(LandmarkFit(w, lm), MeshLaplacian(train.faces, train.num_vertices))


@dataclass
class RefinedStats:
    """One variant's pooled error, landmark residual and roughness (decoded and true)."""

    error: ErrorStats
    residual_max: float = 0.0
    residual_sum: float = 0.0
    residual_count: int = 0
    rough_sum: float = 0.0
    true_rough_sum: float = 0.0
    frames: int = 0
    extra: dict = field(default_factory=dict)

    def add(self, pred: np.ndarray, gt: np.ndarray, target: np.ndarray, landmarks: np.ndarray,
            lap: MeshLaplacian, clean: np.ndarray) -> None:
        self.error.add(pred, gt)
        r = np.linalg.norm(pred[:, landmarks] - target, axis=-1)
        self.residual_max = max(self.residual_max, float(r.max(initial=0.0)))
        self.residual_sum += float(r.sum())
        self.residual_count += int(r.size)
        moving = np.linalg.norm(clean, axis=-1) > MOVING_MM
        self.rough_sum += float(lap.roughness(pred, moving).sum())
        self.true_rough_sum += float(lap.roughness(clean, moving).sum())
        self.frames += len(pred)

    def merge(self, other: RefinedStats) -> RefinedStats:
        return RefinedStats(self.error.merge(other.error), max(self.residual_max, other.residual_max),
                            self.residual_sum + other.residual_sum, self.residual_count + other.residual_count,
                            self.rough_sum + other.rough_sum, self.true_rough_sum + other.true_rough_sum,
                            self.frames + other.frames)

    @property
    def roughness_ratio(self) -> float:
        return self.rough_sum / max(self.true_rough_sum, 1e-12)

    def summary(self) -> dict:
        return {**self.error.summary(), "landmark_residual_max_mm": round(self.residual_max, 4),
                "landmark_residual_mean_mm": round(self.residual_sum / max(self.residual_count, 1), 4),
                "roughness": round(self.rough_sum / max(self.frames, 1), 4),
                "true_roughness": round(self.true_rough_sum / max(self.frames, 1), 4),
                "roughness_ratio": round(self.roughness_ratio, 3)}


def variants(method: str) -> tuple[str, ...]:
    return (BEFORE, FIT, SMOOTH_FIT) if method in SMOOTHED else (BEFORE, FIT)


def score(method, name: str, fs, clean, refiner: Refiner, batch: int = 64) -> dict[str, RefinedStats]:
    """{variant: stats} of ``method`` on the FrameSet ``fs``, every variant from the same predictions.

    ``clean``: the noise-free FrameSet of the same frames (the truth's roughness), or None (use ``fs``)."""
    clean = fs if clean is None else clean
    if clean.dense.shape != fs.dense.shape:
        raise ValueError(f"the clean test frames {clean.dense.shape} do not match the test frames {fs.dense.shape}")
    out = {v: RefinedStats(ErrorStats(fs.neutrals.shape[1])) for v in variants(name)}
    lm = refiner.fit.landmarks
    s_it, s_step = SMOOTH
    for a in range(0, len(fs), batch):
        sl = slice(a, a + batch)
        pred = np.asarray(method.predict(fs.landmark[sl], fs.neutral_of(sl)), np.float32)
        target = fs.landmark[sl]
        args = (fs.dense[sl], target, lm, refiner.lap, clean.dense[sl])
        out[BEFORE].add(pred, *args)
        out[FIT].add(refiner.fit.apply(pred, target), *args)
        if SMOOTH_FIT in out:
            out[SMOOTH_FIT].add(refiner.fit.apply(refiner.lap.smooth(pred, s_it, s_step), target), *args)
    return out


def clean_set(name: str, rig: str, frame_step: int, seed: int) -> FaceData:
    """A preset of a rig synthesised exactly as :func:`training.data.synth.presets.cached_preset` does but
    without the vertex noise (the noise is drawn after the weights, so the frames are the same)."""
    from training.data.synth.generate import synthesise
    from training.data.synth.presets import get_preset, get_rig

    r, pre = get_rig(rig), get_preset(name)
    return synthesise(r, pre.subjects, pre.labels, pre.recipes, seed=seed, frame_step=frame_step, progress=False,
                      source=f"synth:{name}:{r.name}", noise_mm=0.0)


def clean_tests(rig: str, s, log=print):
    """``clean(split, protocol)``: the noise-free copy of a split's test FaceData under the evaluation
    settings ``s`` (None on toy or quick data), each preset synthesised once, when first asked for."""
    from . import protocols as P

    made: dict = {}
    test_set = {"expression": "coma-like", "identity": "coma-like", "cross": "emotions", "cross_reverse": "coma-like",
                "expression_holdout": "emotions", "identity_holdout": "emotions"}
    splitter = {"expression": lambda d: P.expression_folds(d, s.folds),
                "identity": lambda d: P.identity_folds(d, s.folds),
                "expression_holdout": lambda d: [P.expression_holdout(d, 2, s.seed)],
                "identity_holdout": lambda d: [P.identity_holdout(d, 10, s.seed)]}

    def clean(split: P.Split, proto: str):
        if s.data == "toy" or s.quick:
            return None
        name = test_set[proto]
        if name not in made:
            log(f"{rig}: synthesising {name} without vertex noise (the truth's roughness)")
            made[name] = clean_set(name, rig, s.coma_step if name == "coma-like" else s.emo_step, s.seed)
        if proto not in splitter:  # cross-set: the whole other preset is the test set
            return made[name]
        return next(c.test for c in splitter[proto](made[name]) if c.name == split.name)

    return clean
