"""Muscle models that turn a contraction into a displacement field (N, 3) mm, after Waters (1987).

* :func:`linear_muscle` - a muscle from a bony ``attach`` point to a skin ``insert`` point pulls the
  skin in a cone around its axis towards the attachment; angular fall-off ``cos(angle / cone * pi/2)``,
  radial fall-off rising from the attachment to ``start`` (a fraction of the muscle length) and falling
  to zero at ``reach`` (a multiple of it). Both fall-offs are squared (Waters' cosines, made C1 at the
  edge of the zone so the skin shows no crease there). At contraction 1 the peak displacement is
  ``amount`` mm.
* :func:`sphincter` - an elliptical ring muscle (orbicularis oris / oculi) squeezes the skin towards
  its centre in the face plane (per-axis factors) and pushes it forward, with an elliptical cosine
  fall-off.

All fields are linear in the contraction (the deltas of a shape at weight 1).
"""

from __future__ import annotations

import numpy as np


def smoothstep(e0: float, e1: float, v: np.ndarray) -> np.ndarray:
    """0 at ``e0``, 1 at ``e1`` (either order), C1-smooth in between."""
    t = np.clip((np.asarray(v, dtype=np.float64) - e0) / (e1 - e0), 0, 1)
    return t * t * (3 - 2 * t)


def gaussian(points: np.ndarray, centre, sigma) -> np.ndarray:
    """An axis-aligned Gaussian window (N,) in the front view (x, y) or in 3D (len(centre) == 3)."""
    c = np.asarray(centre, dtype=np.float64)
    s = np.asarray(sigma, dtype=np.float64)
    d = (points[:, : len(c)] - c) / s
    return np.exp(-0.5 * (d ** 2).sum(1))


def linear_muscle(points: np.ndarray, attach, insert, amount: float, *, cone: float = 40.0,
                  start: float = 0.85, reach: float = 1.35, mask: np.ndarray | None = None) -> np.ndarray:
    """Displacement (N, 3) of a Waters linear muscle at contraction 1 (peak ``amount`` mm)."""
    a = np.asarray(attach, dtype=np.float64)
    axis = np.asarray(insert, dtype=np.float64) - a
    length = np.linalg.norm(axis)
    rel = points - a
    dist = np.maximum(np.linalg.norm(rel, axis=1), 1e-9)
    cosang = np.clip(rel @ axis / (dist * length), -1, 1)
    ang = np.arccos(cosang) / np.deg2rad(cone)
    angular = np.where(ang < 1, np.cos(ang * np.pi / 2), 0.0) ** 2
    rs, rf = start * length, reach * length
    radial = np.where(dist < rs, np.cos((1 - dist / rs) * np.pi / 2),
                      np.where(dist < rf, np.cos((dist - rs) / (rf - rs) * np.pi / 2), 0.0)) ** 2
    k = angular * radial
    if mask is not None:
        k = k * mask
    return amount * k[:, None] * (-rel / dist[:, None])


def sphincter(points: np.ndarray, centre, radii, *, squeeze=(0.3, 0.1), forward: float = 0.0,
              mask: np.ndarray | None = None) -> np.ndarray:
    """Displacement (N, 3) of an elliptical sphincter at contraction 1.

    Skin at front-view offset (dx, dy) from ``centre`` moves by ``-squeeze * (dx, dy)`` and ``forward``
    mm along z, times ``cos(rho * pi / 2)`` with ``rho`` the elliptical radius (1 at ``radii``).
    """
    c = np.asarray(centre, dtype=np.float64)
    d = points[:, :2] - c[:2]
    rho = np.sqrt(((d / np.asarray(radii, dtype=np.float64)) ** 2).sum(1))
    f = np.where(rho < 1, np.cos(rho * np.pi / 2), 0.0)
    if mask is not None:
        f = f * mask
    out = np.zeros_like(points)
    out[:, 0] = -squeeze[0] * d[:, 0] * f
    out[:, 1] = -squeeze[1] * d[:, 1] * f
    out[:, 2] = forward * f
    return out
