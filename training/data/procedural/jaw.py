"""The hinged jaw: smooth skin weights and a weighted rigid pose, vectorised over frames.

A vertex with jaw weight ``w`` moves by the jaw pose scaled by ``w``: a rotation by ``w * angle``
about the temporomandibular hinge (the x axis through :data:`HINGE`) for jawOpen, a rotation by
``w * yaw`` about the vertical axis through the hinge for jawLeft/jawRight, and ``w * forward`` mm
along z for jawForward. Vertices with ``w == 1`` (lower lip, chin, jaw) move rigidly. On the lip slit
the weights jump: the lower-lip copies have weight 1, the upper-lip originals 0, so the lips part.
"""

from __future__ import annotations

import numpy as np

from .muscles import smoothstep
from .surface import MOUTH_HALF, MOUTH_Y, Grid

HINGE = np.array([0.0, -24.0, 4.0])  # a point on the hinge axis (mm)
OPEN_ANGLE = 0.25  # rad at jawOpen = 1
YAW_ANGLE = 0.085  # rad at jawLeft = 1 (the chin moves ~8 mm)
FORWARD = 6.0  # mm at jawForward = 1
JAW_SHAPES = ("jawOpen", "jawForward", "jawLeft", "jawRight")


def jaw_weights(grid: Grid, points: np.ndarray) -> np.ndarray:
    """Skin weights (N,) in [0, 1] of the jaw."""
    x, y, z = points.T
    ax = np.abs(x)
    front = np.cos(grid.theta[grid.col]) > 0
    # the boundary runs along the lip line and rises towards the hinge beside the mouth
    yb = MOUTH_Y + np.clip(ax - MOUTH_HALF, 0, None) * 0.85
    band = 3.0 + 0.45 * np.clip(ax - MOUTH_HALF + 4, 0, None)
    generic = smoothstep(yb + band, yb - band, y)
    below_slit = (grid.row < grid.mouth_row) | (grid.lower & (grid.slit == 3))
    m0, m1 = grid.slit_cols[3]
    in_mouth = front & (grid.col >= m0) & (grid.col <= m1)
    mouth_zone = smoothstep(MOUTH_HALF + 0.5, MOUTH_HALF - 15.0, ax) * in_mouth
    w = mouth_zone * below_slit + (1 - mouth_zone) * generic
    w = w * smoothstep(-4.0, 24.0, z)  # the jaw lies in front of the ear
    w = w * smoothstep(-138.0, -106.0, y)  # the neck stays
    return w


def lip_part(grid: Grid, points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The linear part of jawOpen (N, 3): the upper lip lifts a little as the lips part (zero where w == 1)."""
    x, y = points[:, 0], points[:, 1]
    t = np.clip(x / (MOUTH_HALF + 2.0), -1, 1)
    band = np.exp(-0.5 * ((y - MOUTH_Y) / 6.0) ** 2) * (1 - t ** 2) * (np.cos(grid.theta[grid.col]) > 0)
    out = np.zeros_like(points)
    out[:, 1] = 2.0 * band * (1 - weights) ** 2
    out[:, 2] = 0.6 * band * (1 - weights) ** 2
    return out


def pose_jaw(points: np.ndarray, weights: np.ndarray, open_: np.ndarray, yaw: np.ndarray,
             forward: np.ndarray) -> np.ndarray:
    """Displacements (T, N, 3) for per-frame jaw weights ``open_``, ``yaw`` (left - right), ``forward`` (T,)."""
    idx, moved = pose_region(points, weights, open_, yaw, forward)
    out = np.zeros((len(moved), len(points), 3))
    out[:, idx] = moved
    return out


def pose_region(points: np.ndarray, weights: np.ndarray, open_: np.ndarray, yaw: np.ndarray,
                forward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(indices of the skinned vertices (K,), their displacements (T, K, 3)): the jaw pose's support."""
    idx = np.flatnonzero(weights > 0)
    rel = points[idx] - HINGE
    wv = weights[idx][None]
    a = np.asarray(open_, dtype=np.float64)[:, None] * (OPEN_ANGLE * wv)
    b = np.asarray(yaw, dtype=np.float64)[:, None] * (YAW_ANGLE * wv)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    x, y, z = rel[:, 0], rel[:, 1], rel[:, 2]
    z1 = cb * z - sb * x
    out = np.empty(a.shape + (3,))
    out[..., 0] = cb * x + sb * z - x
    out[..., 1] = ca * y - sa * z1 - y
    out[..., 2] = sa * y + ca * z1 - z + np.asarray(forward, dtype=np.float64)[:, None] * (FORWARD * wv)
    return idx, out
