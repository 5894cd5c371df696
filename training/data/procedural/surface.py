"""The procedural head surface: a (row, column) grid all round a head and neck stub, with slits.

Coordinates (mm): x to the subject's left, y up (0 at the eye line), z out of the face. The head is
swept by horizontal polar-superellipse rings (half-width ``w``, front depth ``d``, back depth ``b``)
along a sagittal profile from the neck, under the chin, over the face and forehead to the crown. A row
is one ring (profile arc length ``s``, mm); a column is one ring angle ``theta`` (0 at the midline,
+ to the subject's left, the seam at the back), denser at the face. Rows are denser around the eyes
and the mouth. A fan closes the crown (the last vertex); the neck end is the only open boundary.

Three *slits* lie on grid rows: the two eye lines and the lip line. Their interior vertices are
duplicated; the originals belong to the upper lid / upper lip, the copies (appended after the grid
vertices) to the lower lid / lower lip, so the openings can part. The eyes are opened in the neutral
by a smooth warp of the rows (:func:`lid_warp`); the mouth is closed in the neutral.

Everything here is topology and base geometry; the facial features are added by :mod:`.features`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import PchipInterpolator

# Sagittal profile knots: (y, front depth d, half-width w, back depth b) from the throat to the crown.
PROFILE = np.array([
    [-150.0, 46.0, 52.0, 50.0],
    [-126.0, 48.0, 53.0, 52.0],
    [-111.0, 57.0, 49.0, 54.0],
    [-105.0, 68.0, 44.0, 56.0],
    [-100.0, 78.0, 38.0, 58.0],
    [-92.0, 84.0, 45.0, 60.0],
    [-80.0, 84.0, 53.0, 64.0],
    [-64.0, 86.0, 59.0, 72.0],
    [-46.0, 86.0, 62.0, 82.0],
    [-24.0, 83.0, 68.0, 92.0],
    [0.0, 82.0, 72.0, 98.0],
    [16.0, 87.0, 74.0, 100.0],
    [40.0, 85.0, 74.0, 98.0],
    [64.0, 73.0, 67.0, 90.0],
    [84.0, 52.0, 54.0, 72.0],
    [96.0, 28.0, 34.0, 48.0],
    [100.0, 10.0, 16.0, 20.0],
])
SUPER = 2.2  # superellipse exponent of the rings (2 = ellipse; larger = flatter face)
EYE_Y = -1.0  # the eye slit (lid line) height
EYE_X = 32.0  # eye centre, |x|
EYE_HALF = 14.5  # half the eye-opening width
MOUTH_Y = -62.0  # the lip line
MOUTH_HALF = 24.5  # half the mouth width
LID_UPPER, LID_LOWER = 6.0, 3.6  # neutral opening of the lids above / below the lid line (mm)
LID_REACH_UP, LID_REACH_DOWN = 19.0, 11.0  # how far up / down the lid warp reaches


@dataclass(frozen=True)
class Grid:
    """Topology and base parameters of the surface (shared by every subject and frame)."""

    theta: np.ndarray  # (J,) column angles
    s: np.ndarray  # (R,) row profile arc lengths
    row: np.ndarray  # (N,) row of each vertex
    col: np.ndarray  # (N,) column of each vertex
    lower: np.ndarray  # (N,) bool: a slit copy on the lower side (lower lid / lower lip)
    slit: np.ndarray  # (N,) int: 0 none, 1 left eye, 2 right eye, 3 mouth (slit vertices, both sides)
    faces: np.ndarray  # (F, 3) int64
    pole: int  # the crown vertex (last)
    eye_row: int
    mouth_row: int
    centre_col: int
    slit_cols: dict  # slit id -> (first interior col, last interior col)

    @property
    def shape(self) -> tuple[int, int]:
        return len(self.s), len(self.theta)

    def index(self, r: int, c: int, lower: bool = False) -> int:
        """The vertex index of grid point (row, column); ``lower`` picks the slit copy if there is one."""
        base = r * len(self.theta) + c
        if lower:
            hit = np.flatnonzero(self.lower & (self.row == r) & (self.col == c))
            if len(hit):
                return int(hit[0])
        return int(base)


def _profile():
    """Smooth profile functions of arc length: (total length, y(s), d(s), w(s), b(s))."""
    t = np.linspace(0, len(PROFILE) - 1, 4000)
    knots = np.arange(len(PROFILE))
    y, d, w, b = (PchipInterpolator(knots, PROFILE[:, k])(t) for k in range(4))
    seg = np.hypot(np.diff(y), np.diff(d))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return s, y, d, w, b


_S, _Y, _D, _W, _B = _profile()


def profile_at(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(y, d, w, b) of the sagittal profile at arc lengths ``s``."""
    return tuple(np.interp(s, _S, a) for a in (_Y, _D, _W, _B))


def s_of_y(y: float) -> float:
    """Arc length of the (face part of the) profile at height ``y``."""
    front = _S > _S[np.argmin(_Y)]
    return float(np.interp(y, _Y[front], _S[front]))


def _rows(count: int) -> np.ndarray:
    """Row arc lengths: denser around the eyes and the lips; the slit rows hit exactly."""
    s = np.linspace(0, _S[-1], 3000)
    y = np.interp(s, _S, _Y)
    se, sm = s_of_y(EYE_Y), s_of_y(MOUTH_Y)
    face = (s > s_of_y(-100.0)) & (s < s_of_y(60.0))
    rho = 0.09 + 0.13 * face + 0.38 * np.exp(-0.5 * ((s - se) / 9.0) ** 2)
    rho += 0.30 * np.exp(-0.5 * ((s - sm) / 8.0) ** 2) + 0.08 * np.exp(-0.5 * ((y + 38) / 10.0) ** 2) * face
    cum = np.concatenate([[0.0], np.cumsum((rho[1:] + rho[:-1]) / 2 * np.diff(s))])
    rows = np.interp(np.linspace(0, cum[-1], count), cum, s)
    for target in (se, sm):
        rows[np.argmin(np.abs(rows - target))] = target
    return rows


def _columns(half: int) -> np.ndarray:
    """Ring angles all round the head (the seam at the back), denser at the face."""
    u = np.arange(-half, half) / half
    return np.pi * (0.3 * u + 0.7 * u ** 3)


def ring_point(theta: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Base head points (..., 3) at ring angle ``theta`` and profile arc length ``s``."""
    y, d, w, b = profile_at(s)
    sn, cs = np.sin(theta), np.cos(theta)
    k = (np.abs(sn) ** SUPER + np.abs(cs) ** SUPER) ** (-1.0 / SUPER)  # polar superellipse: smooth
    x = w * sn * k
    z = np.where(cs >= 0, d, b) * cs * k
    return np.stack([x, y, z], axis=-1)


def opening_profile(x: np.ndarray, centre: float, half: float, power: float = 0.7) -> np.ndarray:
    """The almond shape of an opening along x: 1 at the centre, 0 at and beyond the corners."""
    t = np.clip((x - centre) / half, -1, 1)
    return (1 - t ** 2) ** power


def lid_warp(grid: Grid, x: np.ndarray, upper: dict, lower: dict) -> np.ndarray:
    """Row shift (N,) in mm of arc length that opens each eye.

    ``upper[side]`` / ``lower[side]`` ('L' / 'R') are how far the upper lid rises and the lower lid sinks
    from the lid line at the centre of the opening (negative values move the other way). ``x`` is the
    x of each vertex's column at the eye row (fixed by the topology).
    """
    s = grid.s[grid.row]
    se = grid.s[grid.eye_row]
    shift = np.zeros(len(s))
    front = np.cos(grid.theta[grid.col]) > 0
    for side, sign in (("L", 1.0), ("R", -1.0)):
        prof = opening_profile(x, sign * EYE_X, EYE_HALF) * (sign * x > 0) * front
        up = (s >= se) & ~grid.lower
        tu = np.clip((s - se) / LID_REACH_UP, 0, 1)
        td = np.clip((se - s) / LID_REACH_DOWN, 0, 1)
        shift += np.where(up, upper[side] * prof * (1 - tu) ** 2, -lower[side] * prof * (1 - td) ** 2)
    return shift


def build_grid(rows: int = 56, half_cols: int = 45) -> Grid:
    """The topology: grid vertices row-major, then the lower copies of the slit interiors."""
    theta = _columns(half_cols)
    s = _rows(rows)
    R, J = len(s), len(theta)
    eye_row = int(np.argmin(np.abs(s - s_of_y(EYE_Y))))
    mouth_row = int(np.argmin(np.abs(s - s_of_y(MOUTH_Y))))
    ids = np.arange(R * J).reshape(R, J)
    row, col = np.divmod(np.arange(R * J), J)
    slit = np.zeros(R * J, np.int64)
    lower = np.zeros(R * J, bool)
    below = ids.copy()  # vertex used by the quads *below* each grid point (slit copies there)
    extra_row, extra_col, extra_slit = [], [], []
    slit_cols = {}
    nxt = R * J
    for sid, r, centre, half in ((1, eye_row, EYE_X, EYE_HALF), (2, eye_row, -EYE_X, EYE_HALF),
                                 (3, mouth_row, 0.0, MOUTH_HALF)):
        x = ring_point(theta, np.full(J, s[r]))[:, 0]
        inner = np.flatnonzero((np.abs(x - centre) < half) & (np.cos(theta) > 0))
        c0, c1 = int(inner.min()), int(inner.max())
        slit_cols[sid] = (c0, c1)
        slit[ids[r, c0 - 1:c1 + 2]] = sid
        for c in range(c0, c1 + 1):
            below[r, c] = nxt
            extra_row.append(r)
            extra_col.append(c)
            extra_slit.append(sid)
            nxt += 1
    pole = nxt
    row = np.concatenate([row, extra_row, [R - 1]])
    col = np.concatenate([col, extra_col, [0]])
    slit = np.concatenate([slit, extra_slit, [0]])
    lower = np.concatenate([lower, np.ones(len(extra_row), bool), [False]])
    faces = _triangulate(ids, below, J // 2, pole)
    return Grid(theta, s, row, col, lower, slit, faces, pole, eye_row, mouth_row, J // 2, slit_cols)


def _triangulate(ids: np.ndarray, below: np.ndarray, centre: int, pole: int) -> np.ndarray:
    """Two triangles per quad (columns wrap), diagonals mirrored about the midline, outward winding;
    a fan closes the crown."""
    # quads above a slit row use its originals (upper side), quads below it use its lower copies
    nxt = np.roll(np.arange(ids.shape[1]), -1)
    a = ids[:-1].reshape(-1)  # (r, c)
    b = ids[:-1, nxt].reshape(-1)  # (r, c+1)
    c = below[1:, nxt].reshape(-1)  # (r+1, c+1)
    d = below[1:].reshape(-1)  # (r+1, c)
    cols = np.tile(np.arange(ids.shape[1]), ids.shape[0] - 1)
    left = cols < centre
    t1 = np.where(left[:, None], np.stack([a, b, c], 1), np.stack([a, b, d], 1))
    t2 = np.where(left[:, None], np.stack([a, c, d], 1), np.stack([b, c, d], 1))
    fan = np.stack([ids[-1], ids[-1, nxt], np.full(ids.shape[1], pole)], 1)
    return np.concatenate([t1, t2, fan]).astype(np.int64)
