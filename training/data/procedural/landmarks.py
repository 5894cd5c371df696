"""The 68 Multi-PIE landmarks of the procedural face, as vertex indices, and the left/right mirror map.

Standard order (subject's right = -x first): jaw 0-16, brows 17-26, nose bridge 27-30 and base
31-35, eyes 36-47 (corners on the slit ends, lid points on the upper originals / lower copies),
outer lips 48-59, inner lips 60-67 (corners at the slit ends, 61-63 on the upper lip edge, 65-67 on
the lower lip edge, so the inner lips part with jawOpen). The right half is chosen, the left half is
its mirror, so the landmarks are exactly symmetric on the symmetric neutral.
"""

from __future__ import annotations

import numpy as np

from .surface import Grid

# Right-half 2D targets (x, y) in mm, picked as the nearest front vertex.
_JAW = [(-71, -6), (-70, -22), (-67, -38), (-63, -53), (-56, -67), (-47, -80), (-36, -90), (-20, -98)]
_BROW = [(-51, 14), (-43, 18.5), (-33, 20), (-23, 19), (-13, 16)]
_NOSE_BASE = [(-12, -41), (-6, -44)]
_UPPER_OUT = [(-17, -56.5), (-7, -53.0)]
_LOWER_OUT = [(-8, -71.5), (-17, -69)]


def mirror_map(grid: Grid) -> np.ndarray:
    """Index of each vertex's mirror image (x -> -x)."""
    R, J = grid.shape
    key = (grid.row * J + grid.col) * 2 + grid.lower
    mkey = (grid.row * J + (J - grid.col) % J) * 2 + grid.lower
    lookup = np.full(2 * R * J, -1, np.int64)
    grid_or_copy = np.arange(len(key)) != grid.pole  # the crown shares (row, col) with a grid vertex
    lookup[key[grid_or_copy]] = np.flatnonzero(grid_or_copy)
    out = lookup[mkey]
    out[grid.pole] = grid.pole
    return out


def _nearest(points: np.ndarray, front: np.ndarray, targets) -> list[int]:
    cand = np.flatnonzero(front)
    t = np.asarray(targets, dtype=np.float64)
    d = np.linalg.norm(points[cand, None, :2] - t[None], axis=2)
    return [int(cand[k]) for k in d.argmin(0)]


def _on_row(grid: Grid, points: np.ndarray, row: int, lower: bool, xs) -> list[int]:
    cand = np.flatnonzero((grid.row == row) & (np.cos(grid.theta[grid.col]) > 0) & (grid.lower == lower)
                          if lower else (grid.row == row) & (np.cos(grid.theta[grid.col]) > 0) & ~grid.lower)
    return [int(cand[np.argmin(np.abs(points[cand, 0] - x))]) for x in xs]


def multi_pie_68(grid: Grid, points: np.ndarray) -> np.ndarray:
    """The 68 landmark vertex indices on ``points`` (the neutral of ``grid``)."""
    m = mirror_map(grid)
    front = (np.cos(grid.theta[grid.col]) > 0.25) & ~grid.lower
    c = grid.centre_col
    er, mr = grid.eye_row, grid.mouth_row
    jaw_r = _nearest(points, front, _JAW)
    chin = _nearest(points, front & (grid.col == c), [(0, -100)])
    brow_r = _nearest(points, front, _BROW)
    mid = np.flatnonzero((grid.col == c) & ~grid.lower & (np.cos(grid.theta[grid.col]) > 0))
    bridge = [int(mid[np.argmin(np.abs(points[mid, 1] - y) + 100 * (points[mid, 2] < 60))]) for y in (1.0, -10.0, -21.0)]
    nose_front = mid[(points[mid, 1] > -45) & (points[mid, 1] < -20)]
    tip = int(nose_front[np.argmax(points[nose_front, 2])])
    base_r = _nearest(points, front, _NOSE_BASE)
    sub = _nearest(points, front & (grid.col == c), [(0, -46.5)])
    # right eye (x < 0): slit 2; its first interior column is the outer end
    r0, r1 = grid.slit_cols[2]
    outer, inner = grid.index(er, r0 - 1), grid.index(er, r1 + 1)
    xo, xi = points[outer, 0], points[inner, 0]
    third = [xo + (xi - xo) / 3, xo + 2 * (xi - xo) / 3]
    up_r = _on_row(grid, points, er, False, third)
    lo_r = _on_row(grid, points, er, True, third[::-1])
    eye_r = [outer, *up_r, inner, *lo_r]
    # mouth: slit 3, corners at the ends
    m0, m1 = grid.slit_cols[3]
    corner_r = grid.index(mr, m0 - 1)
    outer_corner_r = grid.index(mr, m0 - 2)
    top = _nearest(points, front & (grid.col == c), [(0, -54.3)])
    upper_out = _nearest(points, front, _UPPER_OUT)
    lower_out = _nearest(points, front, _LOWER_OUT)
    bottom = _nearest(points, front & (grid.col == c), [(0, -72.5)])
    xc = points[corner_r, 0]
    in_up = _on_row(grid, points, mr, False, [xc / 2, 0.0])
    in_lo = _on_row(grid, points, mr, True, [0.0, xc / 2])

    def mir(ix):
        return [int(m[i]) for i in ix]

    lm = (jaw_r + chin + mir(jaw_r[::-1])  # 0-16
          + brow_r + mir(brow_r[::-1])  # 17-26
          + bridge + [tip] + base_r + sub + mir(base_r[::-1])  # 27-35
          + eye_r + mir([inner]) + mir(up_r[::-1]) + mir([outer]) + mir(lo_r[::-1])  # 36-47
          + [outer_corner_r] + upper_out + top + mir(upper_out[::-1]) + mir([outer_corner_r])  # 48-54
          + mir(lower_out[::-1]) + bottom + lower_out  # 55-59
          + [corner_r] + in_up + mir(in_up[:1]) + mir([corner_r]) + mir(in_lo[1:]) + in_lo)  # 60-67
    return np.asarray(lm, dtype=np.int64)
