"""The procedural face rig: :func:`make_rig` builds it (deterministic, well under 2 s, no external data).

Units mm; x to the subject's left, y up (0 at the eye line), z out of the face. About 5,100
vertices over the whole head and a neck stub, with open eyes and a lip slit (see :mod:`.surface`).
"""

from __future__ import annotations

import numpy as np
from facemotion_runtime.errors import InputError

from ..rig import Rig
from .expressions import build_shapes
from .features import positions
from .identity import identity_basis
from .jaw import JAW_SHAPES, jaw_weights, lip_part, pose_region
from .landmarks import mirror_map, multi_pie_68
from .surface import Grid, build_grid


class ProceduralRig(Rig):
    """A :class:`Rig` whose jaw shapes are rigid rotations/translations of a skinned jaw region.

    ``shape_deltas`` holds, for every shape, its delta at weight 1 (for the jaw shapes, the pose at
    weight 1, so a purely linear consumer still gets a sensible shape); :meth:`expression_deltas`
    blends the other shapes linearly and poses jawOpen / jawLeft - jawRight / jawForward as a weighted
    rotation about the hinge (:func:`.jaw.pose_jaw`) plus a small linear part off the jaw (``jaw_linear``:
    the upper lip lifting as the lips part). ``grid``, ``mirror`` (vertex -> its mirror image) and
    ``jaw_weights`` (N,) are extras of this rig.
    """

    grid: Grid | None = None
    mirror: np.ndarray | None = None
    jaw_weights: np.ndarray | None = None
    jaw_linear: np.ndarray | None = None  # (4, N, 3) linear parts of the jaw shapes (JAW_SHAPES order)
    _linear: np.ndarray | None = None  # cached (S_linear, N * 3) matrix of the non-jaw deltas

    def expression_deltas(self, weights: np.ndarray) -> np.ndarray:
        """Displacements (T, N, 3) of the neutral for weights (T, S) (or (S,) -> (N, 3))."""
        w = np.asarray(weights, dtype=np.float64)
        single = w.ndim == 1
        w = np.atleast_2d(w)
        if w.shape[-1] != len(self.shape_names):
            raise InputError(f"weights must have {len(self.shape_names)} columns (one per shape name), "
                             f"got shape {w.shape}; build them with rig.weights({{name: weight}})")
        jaw_idx = [self.shape_index(n) for n in JAW_SHAPES]
        lin = np.ones(len(self.shape_names), bool)
        lin[jaw_idx] = False
        n = self.num_vertices
        if self._linear is None or self._linear.shape != (int(lin.sum()), n * 3):
            self._linear = np.ascontiguousarray(self.shape_deltas[lin].reshape(int(lin.sum()), n * 3))
        out = (w[:, lin] @ self._linear).reshape(len(w), n, 3)
        open_, fwd, left, right = (w[:, i] for i in jaw_idx)
        if np.any(w[:, jaw_idx] != 0):
            out += (w[:, jaw_idx] @ self.jaw_linear.reshape(len(jaw_idx), n * 3)).reshape(len(w), n, 3)
            idx, moved = pose_region(self.neutral, self.jaw_weights, open_, left - right, fwd)
            out[:, idx] += moved
        return out[0] if single else out


def make_rig() -> ProceduralRig:
    """Build the procedural rig (deterministic: the same arrays on every call)."""
    grid = build_grid()
    neutral = positions(grid)
    mirror = mirror_map(grid)
    jaw_w = jaw_weights(grid, neutral)
    jaw_linear = np.zeros((len(JAW_SHAPES), len(neutral), 3))
    jaw_linear[JAW_SHAPES.index("jawOpen")] = lip_part(grid, neutral, jaw_w)
    names, deltas = build_shapes(grid, neutral, jaw_w, mirror, jaw_linear[JAW_SHAPES.index("jawOpen")])
    rig = ProceduralRig(
        name="procedural",
        neutral=neutral,
        faces=grid.faces.copy(),
        landmarks=multi_pie_68(grid, neutral),
        shape_names=list(names),
        shape_deltas=deltas,
        identity_basis=identity_basis(grid, neutral, mirror),
    )
    rig.grid = grid
    rig.mirror = mirror
    rig.jaw_weights = jaw_w
    rig.jaw_linear = jaw_linear
    return rig
