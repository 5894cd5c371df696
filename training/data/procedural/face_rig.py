"""The procedural face rig: :func:`make_rig` builds it (deterministic, ~0.5 s, no external data).

Units mm; x to the subject's left, y up (0 at the eye line), z out of the face. About 5,000
vertices over the whole head and a neck stub, with open eyes and a lip slit (see :mod:`.surface`).
"""

from __future__ import annotations

import numpy as np

from ..rig import Rig
from .features import positions
from .identity import identity_basis
from .landmarks import mirror_map, multi_pie_68
from .surface import Grid, build_grid


class ProceduralRig(Rig):
    """A :class:`Rig` whose jaw shapes are rigid rotations/translations of a skinned jaw region.

    ``shape_deltas`` holds, for every shape, its delta at weight 1 (the linear part; for the jaw
    shapes, the posed-minus-neutral at weight 1); :meth:`expression_deltas` blends the non-jaw shapes
    linearly and poses the jaw shapes as a weighted rotation about the hinge.
    """

    grid: Grid | None = None
    mirror: np.ndarray | None = None


def make_rig() -> ProceduralRig:
    """Build the procedural rig (deterministic: the same arrays on every call)."""
    grid = build_grid()
    neutral = positions(grid)
    mirror = mirror_map(grid)
    rig = ProceduralRig(
        name="procedural",
        neutral=neutral,
        faces=grid.faces.copy(),
        landmarks=multi_pie_68(grid, neutral),
        shape_names=[],
        shape_deltas=np.zeros((0, len(neutral), 3)),
        identity_basis=identity_basis(grid, neutral, mirror),
    )
    rig.grid = grid
    rig.mirror = mirror
    return rig
