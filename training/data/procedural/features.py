"""Facial features as a smooth height field over the base head, and the neutral vertex positions.

The height ``h(x, y)`` (mm, along the base surface normal) is a sum of smooth bumps and grooves in
front-view coordinates (x to the subject's left, y up, 0 at the eye line): eye sockets with eyeball
bulges under the lids, brow ridge, nose (bridge, tip, alae), cheekbones, the muzzle around the mouth,
lips with a lip line, philtrum, nasolabial folds, chin. :class:`FaceShape` holds the feature
amplitudes and global proportions an identity varies; :func:`positions` evaluates the surface.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .surface import EYE_X, EYE_Y, LID_LOWER, LID_UPPER, MOUTH_HALF, MOUTH_Y, Grid, lid_warp, ring_point


@dataclass(frozen=True)
class FaceShape:
    """Identity parameters (defaults: the rig's neutral face). Scales are factors, others mm."""

    width: float = 1.0
    height: float = 1.0
    depth: float = 1.0
    jaw_width: float = 1.0
    chin: float = 0.0  # chin projection
    chin_height: float = 0.0  # chin lowered (mm)
    nose_length: float = 0.0  # tip lowered (mm)
    nose_projection: float = 1.0
    nose_width: float = 1.0
    brow: float = 0.0  # brow-ridge projection
    lips: float = 1.0  # lip fullness
    cheeks: float = 0.0  # cheekbone projection
    eye_depth: float = 0.0  # deeper sockets
    forehead: float = 0.0  # forehead slope (mm back at the hairline)
    mouth_width: float = 1.0

    def with_(self, **kw) -> FaceShape:
        return replace(self, **kw)


def _g(x, y, cx, cy, sx, sy):
    return np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))


def _smoothstep(e0, e1, v):
    t = np.clip((v - e0) / (e1 - e0), 0, 1)
    return t * t * (3 - 2 * t)


def _smax(a, b, k: float = 0.8):
    """A smooth maximum (no crease where the two surfaces meet)."""
    m = np.maximum(a, b)
    return m + np.log(np.exp(k * (a - m)) + np.exp(k * (b - m))) / k


def _nose(x, y, sh: FaceShape):
    """Bridge from the nasion to the tip, the tip lobule, the alae and the columella."""
    y = 4.0 + (y - 4.0) * 38.0 / (38.0 + sh.nose_length)  # a longer nose: the profile stretched down
    tip_y = -34.0
    knots_y = np.array([-48.0, -45.0, tip_y - 5, tip_y, tip_y + 6, -14.0, -4.0, 4.0, 12.0])
    knots_h = np.array([0.0, 2.0, 16.0, 22.5, 21.0, 15.0, 9.5, 6.5, 0.0]) * sh.nose_projection
    ridge = np.interp(y, knots_y, knots_h)
    sig = np.interp(y, [tip_y - 9, tip_y - 4, tip_y + 2, -18.0, -2.0, 8.0],
                    [10.0, 9.0, 8.0, 6.2, 5.0, 6.0]) * sh.nose_width
    nose = ridge * np.exp(-0.5 * np.abs(x / sig) ** 2.2)
    nose = nose + 2.0 * sh.nose_projection * _g(x, y, 0, tip_y - 0.5, 6.0 * sh.nose_width, 5.0)  # lobule
    alae = 0.0
    for side in (-1, 1):
        ax = side * 11.5 * sh.nose_width
        alae = alae + 8.0 * sh.nose_projection * _g(x, y, ax, tip_y - 6.5, 5.0 * sh.nose_width, 4.6)
        alae = alae - 1.6 * _g(x, y, side * 16.0 * sh.nose_width, tip_y - 4.0, 2.2, 5.0)  # alar crease
    return _smax(nose, alae + 0.3 * nose)


def _eyes(x, y, sh: FaceShape):
    h = 0.0
    for side in (-1, 1):
        cx = side * EYE_X
        h = h - (8.0 + sh.eye_depth) * _g(x, y, cx + side * 1.5, EYE_Y + 1, 17.0, 13.0)
        r2 = ((x - cx) / 21.0) ** 2 + ((y - EYE_Y - 0.5) / 17.0) ** 2
        h = h + 8.0 * np.clip(1 - r2, 0, 1) ** 1.6  # the eyeball under the lids
        h = h - 1.6 * _g(x, y, cx - side * 1.0, EYE_Y + 10.0, 10.0, 1.8)  # upper-lid crease
        h = h + 1.2 * _g(x, y, cx, EYE_Y - 9.0, 10.0, 3.0)  # lower-lid bag
        h = h - 2.0 * _g(x, y, side * 15.5, EYE_Y + 1.0, 3.5, 4.0)  # inner canthus
    return h


def _brows_cheeks(x, y, sh: FaceShape):
    brow = (4.8 + sh.brow) * np.exp(-0.5 * ((y - 15.0 - 0.002 * x ** 2) / 6.5) ** 2) * np.exp(-0.5 * (x / 44) ** 6)
    glabella = 2.0 * _g(x, y, 0, 11.0, 9.0, 7.0)
    h = brow + glabella
    for side in (-1, 1):
        h = h + (6.5 + sh.cheeks) * _g(x, y, side * 47.0, -24.0, 13.0, 11.0)  # cheekbone
        h = h + 3.5 * _g(x, y, side * 34.0, -40.0, 13.0, 14.0)  # cheek fullness
        h = h - 3.0 * _g(x, y, side * 62.0, 18.0, 9.0, 14.0)  # temple
        h = h - 1.2 * _g(x, y, side * 50.0, -52.0, 9.0, 10.0)  # under the cheekbone
    return h


def _mouth(x, y, sh: FaceShape):
    """Muzzle, lips (upper with a cupid's bow, fuller lower), lip line, philtrum, folds, chin."""
    mw = MOUTH_HALF * sh.mouth_width
    r = np.clip(1 - (x / (mw + 1.0)) ** 2, 0, 1)
    lat = r ** 0.8  # lip volume fades to the corners
    du = (y - MOUTH_Y) / (0.4 + 0.6 * np.sqrt(r))  # and the lips get thinner there
    bow = 1.0 * np.exp(-0.5 * ((np.abs(x) - 5.5) / 3.5) ** 2) - 0.8 * np.exp(-0.5 * (x / 2.2) ** 2)
    h = 10.5 * _g(x, y, 0, MOUTH_Y + 4, 24.0, 21.0)  # muzzle (teeth and jaws behind the lips)
    upper = np.exp(-0.5 * ((du - 3.2) / 2.4) ** 2) * (du > -1.0)
    lower = np.exp(-0.5 * ((du + 4.2) / 3.0) ** 2) * (du < 1.0)
    border = np.exp(-0.5 * ((du - 7.2 - bow) / 0.9) ** 2) * (du > 0)
    h = h + sh.lips * lat * (3.6 * upper + 4.2 * lower) + 0.9 * lat * border
    h = h + 0.8 * sh.lips * _g(x, y, 0, MOUTH_Y + 2.5, 5.0, 2.0)  # upper-lip tubercle
    h = h - 1.2 * lat * np.exp(-0.5 * ((y - MOUTH_Y) / 0.9) ** 2)  # the lip line
    h = h - 3.2 * sum(_g(x, y, s * (mw + 1.0), MOUTH_Y + 0.5, 3.5, 4.0) for s in (-1, 1))  # corners
    philtrum = np.exp(-0.5 * ((y - MOUTH_Y - 14.0) / 5.0) ** 2) * (y > MOUTH_Y + 6)
    h = h + philtrum * (0.9 * np.exp(-0.5 * ((np.abs(x) - 5.0) / 1.8) ** 2) - 0.5 * np.exp(-0.5 * (x / 2.5) ** 2))
    for side in (-1, 1):  # nasolabial fold: a groove from the ala past the mouth corner
        t = np.clip((y + 44.0) / -26.0, 0, 1)
        fx = side * (20.0 + 12.0 * t)
        along = np.exp(-0.5 * ((y + 57.0) / 13.0) ** 2)
        h = h - 1.6 * along * np.exp(-0.5 * ((x - fx) / 3.0) ** 2)
        h = h + 1.6 * along * np.exp(-0.5 * ((x - fx - side * 6.0) / 5.0) ** 2)
    chin_y = -89.0 - sh.chin_height
    h = h + (5.5 + sh.chin) * _g(x, y, 0, chin_y, 15.0, 9.0)
    h = h - 2.6 * _g(x, y, 0, -76.5, 14.0, 3.2)  # mentolabial sulcus
    return h


def ears(theta: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Two ears at the sides (a rimmed shell around a hollow concha), height along the normal (mm)."""
    h = 0.0
    for side in (-1, 1):
        r2 = ((theta - side * np.deg2rad(99.0)) / 0.2) ** 2 + ((y + 13.0) / 29.0) ** 2
        shell = np.clip(1 - r2, 0, 1)
        h = h + 11.0 * shell ** 0.6 - 2.5 * np.clip(1 - r2 / 0.4, 0, 1) ** 1.5
    return h


def height(x: np.ndarray, y: np.ndarray, sh: FaceShape) -> np.ndarray:
    """Feature height (mm) over the base head at front-view coordinates (x, y)."""
    return _nose(x, y, sh) + _eyes(x, y, sh) + _brows_cheeks(x, y, sh) + _mouth(x, y, sh)


def eye_column_x(grid: Grid) -> np.ndarray:
    """x of each vertex's column on the eye row (fixed by the topology; drives the lid warp)."""
    return ring_point(grid.theta, np.full(len(grid.theta), grid.s[grid.eye_row]))[grid.col, 0]


def positions(grid: Grid, sh: FaceShape = FaceShape(), upper: dict | None = None,
              lower: dict | None = None) -> np.ndarray:
    """Vertex positions (N, 3) mm for face parameters ``sh`` and lid openings (mm, per side)."""
    upper = {"L": LID_UPPER, "R": LID_UPPER} if upper is None else upper
    lower = {"L": LID_LOWER, "R": LID_LOWER} if lower is None else lower
    theta = grid.theta[grid.col]
    s = grid.s[grid.row] + lid_warp(grid, eye_column_x(grid), upper, lower)
    base = ring_point(theta, s)
    eps = 1e-3
    n = np.cross(ring_point(theta + eps, s) - ring_point(theta - eps, s),
                 ring_point(theta, s + eps) - ring_point(theta, s - eps))
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    front = _smoothstep(0.15, 0.5, np.cos(theta))
    h = height(base[:, 0], base[:, 1], sh) * front + ears(theta, base[:, 1])
    p = base + h[:, None] * n
    top = (grid.row == grid.shape[0] - 1) & (np.arange(len(p)) != grid.pole)
    p[grid.pole] = p[top & ~grid.lower].mean(0) + np.array([0.0, 1.5, 0.0])
    return _proportions(p, sh)


def _proportions(p: np.ndarray, sh: FaceShape) -> np.ndarray:
    """Global proportions: width, height, depth, jaw width, forehead slope."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    jaw = _smoothstep(-35.0, -80.0, y)
    mouth = np.exp(-0.5 * ((x / 32.0) ** 2 + ((y - MOUTH_Y) / 14.0) ** 2)) * _smoothstep(20.0, 50.0, z)
    x = x * (1 + (sh.mouth_width - 1) * mouth)
    near_mouth = np.exp(-0.5 * ((y - MOUTH_Y) / 12.0) ** 2) * _smoothstep(20.0, 50.0, z)
    y = y - 1.8 * np.clip(x / MOUTH_HALF, -1.3, 1.3) ** 2 * near_mouth  # the lip line curves down to the corners
    x = x * sh.width * (1 + (sh.jaw_width - 1) * jaw)
    top = _smoothstep(10.0, 70.0, y)
    z = z * sh.depth - sh.forehead * top * _smoothstep(0.0, 60.0, z)
    y = y * sh.height
    return np.stack([x, y, z], axis=1)
