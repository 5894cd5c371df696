"""Linear 3DMMs of dense displacements, fitted to 68 landmark displacements in closed form.

A linear model is ``d = mean + c @ basis`` over flattened displacements (D = N*3, millimetres).
Given the landmark displacements ``y`` (B, 68, 3) only the landmark rows ``A = basis[:, lm]`` (k, 204)
are observed, so the coefficients are the Tikhonov-regularised least-squares solution

    c = argmin ||c A - (y - mean_lm)||^2 + lam * sum_i c_i^2 / prior_var_i
      = (y - mean_lm) A^T (A A^T + lam diag(1 / prior_var))^-1,

a Gaussian prior with the training coefficients' variances. ``lam`` is picked on a validation split
by the mean dense per-vertex error (see :func:`choose_lambda`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LAMBDA_GRID = tuple(float(v) for v in np.logspace(-4, 3, 15))


@dataclass
class LinearLandmarkModel:
    """``mean`` (D,), ``basis`` (k, D), ``prior_var`` (k,), ``landmarks`` (68,) vertex indices."""

    mean: np.ndarray
    basis: np.ndarray
    prior_var: np.ndarray
    landmarks: np.ndarray
    lam: float = 1.0

    @property
    def rows(self) -> np.ndarray:
        """Flattened (68*3,) indices of the landmark coordinates in a (D,) displacement."""
        return (3 * np.asarray(self.landmarks)[:, None] + np.arange(3)[None]).reshape(-1)

    def projector(self, lam: float | None = None) -> np.ndarray:
        """(204, k): landmark displacement (minus the mean's) -> coefficients."""
        lam = self.lam if lam is None else lam
        a = self.basis[:, self.rows].astype(np.float64)
        m = a @ a.T + lam * np.diag(1.0 / np.maximum(self.prior_var.astype(np.float64), 1e-12))
        return np.linalg.solve(m, a).T

    def coefficients(self, lm_disp: np.ndarray, lam: float | None = None) -> np.ndarray:
        y = np.asarray(lm_disp, np.float64).reshape(len(lm_disp), -1) - self.mean[self.rows]
        return y @ self.projector(lam)

    def predict(self, lm_disp: np.ndarray, neutrals: np.ndarray | None = None) -> np.ndarray:
        """Dense displacements (B, N, 3) mm from landmark displacements (B, 68, 3); ``neutrals`` unused."""
        c = self.coefficients(lm_disp).astype(np.float32)
        out = self.mean[None].astype(np.float32) + c @ self.basis
        return out.reshape(len(lm_disp), -1, 3)


class FittedLinearBaseline:
    """Shared ``predict`` of the linear baselines: their fitted :class:`LinearLandmarkModel` does the work."""

    name: str = "linear"
    model: LinearLandmarkModel | None = None

    def predict(self, lm_disp: np.ndarray, neutrals: np.ndarray | None = None) -> np.ndarray:
        if self.model is None:
            raise RuntimeError(f"{type(self).__name__}.predict called before fit")
        return self.model.predict(lm_disp)


def mean_vertex_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-vertex Euclidean error of (B, N, 3) (or flattened (B, N*3)) arrays."""
    d = (np.asarray(pred, np.float32).reshape(len(gt), -1) - np.asarray(gt, np.float32).reshape(len(gt), -1))
    d = d.reshape(len(gt), -1, 3)
    return float(np.sqrt((d * d).sum(-1)).mean())


def choose_lambda(model: LinearLandmarkModel, val_lm: np.ndarray, val_dense: np.ndarray,
                  grid: tuple[float, ...] = LAMBDA_GRID) -> tuple[float, dict[float, float]]:
    """The ``lam`` of ``grid`` with the lowest validation dense error, and the error per ``lam``."""
    errors = {}
    for lam in grid:
        c = model.coefficients(val_lm, lam).astype(np.float32)
        pred = model.mean[None] + c @ model.basis
        errors[lam] = mean_vertex_error(pred, val_dense)
    best = min(errors, key=errors.get)
    return best, errors
