"""DL-3DMM baseline: a dictionary-learning 3DMM of the dense displacements, fitted to the landmarks.

Sparse dictionary learning (sklearn ``MiniBatchDictionaryLearning``, L1-sparse codes) of the centred,
flattened training displacements (mm) with ``n_atoms`` atoms. For speed the learning runs in the span
of the top ``r`` principal directions (r = min(frames - 1, ``rank``)); the sparse-coding objective is
invariant to that orthonormal change of basis, so it equals learning on the full data projected on that
span (``retained_`` reports the variance it holds). The atoms are mapped back to (N*3). Fitting to landmarks is the prior-scaled ridge of :mod:`._linear`, the prior variance of
each atom being the mean square of its training codes; ``lam`` is picked on a validation split.
"""

from __future__ import annotations

import warnings

import numpy as np
from sklearn.decomposition import MiniBatchDictionaryLearning
from sklearn.exceptions import ConvergenceWarning

from training.data.dataset import FaceData

from ..frames import FrameSet, cached_frame_set, split_takes
from ._linear import LAMBDA_GRID, FittedLinearBaseline, LinearLandmarkModel, choose_lambda
from .pca import frames_pca


class DL3DMM(FittedLinearBaseline):
    """Dictionary-learning 3DMM. ``fit(FaceData)``; ``predict(lm_disp (B,68,3), neutrals) -> (B,N,3)``."""

    def __init__(self, n_atoms: int = 220, alpha: float = 0.05, rank: int = 400, max_iter: int = 5,
                 grid: tuple[float, ...] = LAMBDA_GRID, seed: int = 0):
        self.n_atoms = int(n_atoms)
        self.alpha = alpha  # L1 weight, relative to the RMS norm of the training displacements
        self.rank = rank
        self.max_iter = max_iter
        self.grid = grid
        self.seed = seed
        self.name = "DL-3DMM"
        self.model: LinearLandmarkModel | None = None

    def _build(self, fs: FrameSet) -> LinearLandmarkModel:
        x = fs.dense.reshape(len(fs), -1)
        mean, comps, var, total = frames_pca(fs, self.rank, self.seed)
        self.retained_ = float(var.sum() / max(total, 1e-12))
        z = (x - mean) @ comps.T  # (F, r) coordinates in the principal span
        scale = float(np.sqrt((z ** 2).sum(1).mean())) or 1.0
        dl = MiniBatchDictionaryLearning(
            n_components=self.n_atoms, alpha=self.alpha, batch_size=256, max_iter=self.max_iter,
            fit_algorithm="lars", transform_algorithm="lasso_lars", transform_alpha=self.alpha,
            random_state=self.seed, tol=1e-4)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            codes = dl.fit_transform(z / scale) * scale
        atoms = dl.components_.astype(np.float32) @ comps  # (n_atoms, D), rows of norm <= 1 (most exactly 1)
        prior = (codes.astype(np.float64) ** 2).mean(0) + 1e-6 * float((codes ** 2).mean() + 1e-12)
        self.sparsity_ = float((np.abs(codes) > 1e-8).mean())
        return LinearLandmarkModel(mean, atoms, prior, fs.landmarks)

    def fit(self, data: FaceData) -> DL3DMM:
        """Learn the dictionary on 85 % of the training takes, pick ``lam`` on the other 15 %.

        (Unlike PCA the dictionary is not re-learnt on all the data afterwards: learning is the costly
        step, and the 15 % only sets ``lam``.)"""
        fit_part, val_part = split_takes(data, 0.15, self.seed)
        if val_part.takes and fit_part.takes:
            fs_val = cached_frame_set(val_part)
            self.model = self._build(cached_frame_set(fit_part))
            pick = np.random.default_rng(self.seed).permutation(len(fs_val))[:400]
            lam, self.val_errors_ = choose_lambda(self.model, fs_val.landmark[pick], fs_val.dense[pick], self.grid)
        else:
            self.model, lam = self._build(cached_frame_set(data)), 1.0
        self.model.lam = lam
        self.lam_ = lam
        return self
