"""S2D-Dec losses (mm): L_dr (eq. 8), the landmark-weighted vertex loss L_pr (eq. 9), their sum.

* ``L_dr`` = mean |D_pred - D_gt| over batch, vertices and xyz (L1 of dense displacements).
* ``L_pr`` = mean of w_i |(P + D_pred)_i - (P + D_gt)_i| -- the same difference, on vertices, weighted
  per vertex by ``w_i`` = 1 / min_j ||p_i - Z_j|| (distance of neutral vertex i to the nearest landmark),
  rescaled to [0, 1]: distances are floored at the mesh's mean edge length, so the landmark vertices
  (d = 0) and every vertex within one edge of a landmark get w = 1, and w = edge / d beyond.
* total = beta1 * L_dr + beta2 * L_pr, beta1 = 1, beta2 = 0.1 (paper).
Modes for the Table 4 ablation: ``"dr"`` (L_dr only), ``"dr+pr"`` (L_pr with w = 1), ``"dr+wpr"`` (weighted).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

MODES = ("dr", "dr+pr", "dr+wpr")


def mean_edge_length(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Mean length of the triangle edges (each counted once per face side)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    return float(np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1).mean())


def landmark_weights(neutral: np.ndarray, landmarks: np.ndarray, faces: np.ndarray,
                     floor: float | None = None) -> np.ndarray:
    """(N,) float32 in (0, 1]: w_i = floor / max(min_j d(p_i, Z_j), floor); ``floor`` = mean edge length."""
    from scipy.spatial import cKDTree

    neutral = np.asarray(neutral, np.float64)
    d, _ = cKDTree(neutral[np.asarray(landmarks, np.int64)]).query(neutral)
    floor = mean_edge_length(neutral, faces) if floor is None else float(floor)
    return (floor / np.maximum(d, floor)).astype(np.float32)


class S2DLoss(nn.Module):
    """``beta1 * L_dr + beta2 * L_pr``; ``forward(pred, target)`` -> (total, {"dr", "pr"}) on (B, N, 3) mm."""

    def __init__(self, weights: np.ndarray | torch.Tensor | None = None, mode: str = "dr+wpr",
                 beta1: float = 1.0, beta2: float = 0.1):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"loss mode {mode!r} is not one of {MODES}")
        if mode == "dr+wpr" and weights is None:
            raise ValueError("loss mode 'dr+wpr' needs the per-vertex landmark weights")
        self.mode, self.beta1, self.beta2 = mode, float(beta1), float(beta2)
        w = torch.ones(1) if weights is None or mode != "dr+wpr" else torch.as_tensor(weights, dtype=torch.float32)
        self.register_buffer("weights", w.reshape(1, -1, 1))

    def forward(self, pred: torch.Tensor, target: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
        diff = (pred - target).abs()
        dr = diff.mean()
        if self.mode == "dr":
            return self.beta1 * dr, {"dr": float(dr.detach()), "pr": 0.0}
        pr = (diff * self.weights).mean()
        return self.beta1 * dr + self.beta2 * pr, {"dr": float(dr.detach()), "pr": float(pr.detach())}


def vertex_error_mm(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean per-vertex Euclidean error (mm) of (B, N, 3) tensors."""
    return (pred - target).norm(dim=-1).mean()
