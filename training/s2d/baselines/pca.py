"""PCA-k 3DMM baseline: PCA of the training dense displacements, fitted to the landmarks.

The basis is the top-k principal directions of the flattened (N*3) training displacements (mm),
``prior_var`` their variances. Fitting solves the Tikhonov-regularised least squares of
:mod:`._linear` on the landmark rows; ``lam`` is picked on a 15 % take-level validation split of the
training data (basis refitted on all the training data afterwards). ``k`` is capped at the number of
training frames minus one; ``k99_`` reports how many components hold 99 % of the variance.
"""

from __future__ import annotations

import numpy as np

from training.data.dataset import FaceData

from ..frames import FrameSet, cached_frame_set, split_takes
from ._linear import LAMBDA_GRID, FittedLinearBaseline, LinearLandmarkModel, choose_lambda

_MEMO: dict = {}


def pca_basis(x: np.ndarray, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """mean (D,), components (k, D), variances (k,), total variance of the (F, D) data ``x``.

    Exact PCA through the (F, F) Gram matrix (one GEMM + a small eigendecomposition; fast for F << D).
    Directions with a variance below 1e-6 of the largest (the numerical null space) are dropped, so
    fewer than ``k`` may come back.
    """
    x = np.asarray(x, np.float32)
    mean = x.mean(0)
    xc = x - mean
    k = int(max(1, min(k, len(x) - 1)))
    gram = (xc @ xc.T).astype(np.float64)
    evals, evecs = np.linalg.eigh(gram)
    order = np.argsort(evals)[::-1][:k]
    order = order[evals[order] > 1e-6 * max(float(evals[order[0]]), 1e-30)]  # drop the numerical null space
    evals = evals[order]
    comps = evecs[:, order].T.astype(np.float32) @ xc
    comps /= np.maximum(np.linalg.norm(comps, axis=1, keepdims=True), 1e-30)
    denom = max(len(x) - 1, 1)
    total = float(np.trace(gram) / denom)
    return mean, comps.astype(np.float32), evals / denom, total


def frames_pca(fs: FrameSet, k: int, seed: int = 0):
    """:func:`pca_basis` of a frame set's dense displacements, memoised for the frame set's data.

    The PCA-k baselines and DL-3DMM of one split share one decomposition (the largest k asked).
    """
    key = (id(fs.dense), fs.dense.shape)
    hit = _MEMO.get(key)
    if hit is None or hit[0] is not fs.dense or hit[2] < min(k, len(fs) - 1):
        if len(_MEMO) >= 2:  # a split's fit part and all its training frames
            _MEMO.pop(next(iter(_MEMO)))
        asked = max(k, 400)
        hit = (fs.dense, pca_basis(fs.dense.reshape(len(fs), -1), asked, seed), min(asked, len(fs) - 1))
        _MEMO[key] = hit
    mean, comps, var, total = hit[1]
    return mean, comps[:k], var[:k], total


class PCA3DMM(FittedLinearBaseline):
    """PCA-k 3DMM. ``fit(train FaceData)``; ``predict(lm_disp (B,68,3), neutrals) -> (B,N,3)`` mm."""

    def __init__(self, k: int = 220, grid: tuple[float, ...] = LAMBDA_GRID, seed: int = 0):
        self.k = int(k)
        self.grid = grid
        self.seed = seed
        self.name = f"PCA-{self.k}"
        self.model: LinearLandmarkModel | None = None
        self.k99_: int | None = None
        self.val_errors_: dict[float, float] = {}

    def _build(self, fs: FrameSet) -> LinearLandmarkModel:
        mean, comps, var, total = frames_pca(fs, self.k, self.seed)
        frac = np.cumsum(var) / max(total, 1e-12)
        self.k99_ = int(np.searchsorted(frac, 0.99) + 1) if frac[-1] >= 0.99 else None
        self.explained_ = float(frac[-1])
        return LinearLandmarkModel(mean, comps, var, fs.landmarks)

    def fit(self, data: FaceData) -> PCA3DMM:
        fit_part, val_part = split_takes(data, 0.15, self.seed)
        if val_part.takes and fit_part.takes:
            fs_fit, fs_val = cached_frame_set(fit_part), cached_frame_set(val_part)
            pick = np.random.default_rng(self.seed).permutation(len(fs_val))[:400]
            model = self._build(fs_fit)
            lam, self.val_errors_ = choose_lambda(model, fs_val.landmark[pick], fs_val.dense[pick], self.grid)
            del fs_fit, fs_val
        else:
            lam = 1.0
        self.model = self._build(cached_frame_set(data))
        self.model.lam = lam
        self.n_components_ = len(self.model.basis)
        self.lam_ = lam
        return self
