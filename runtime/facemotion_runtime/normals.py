"""Vertex normals of triangle meshes: the one implementation (area-weighted), for the writers, the preview
renderer and the training data's deformation transfer."""

from __future__ import annotations

import numpy as np


def vertex_normals(vertices: np.ndarray, faces: np.ndarray, undefined: tuple[float, float, float] = (0.0, 0.0, 0.0),
                   ) -> np.ndarray:
    """Area-weighted unit vertex normals of ``(..., N, 3)`` vertices, float64 ``(..., N, 3)``.

    Each vertex sums the cross products of its faces (length = twice the face area), so large faces count
    more and the result does not depend on how quads were split; a vertex in no non-degenerate face gets
    ``undefined``. Vectorised: three scatter-adds over the faces, any number of leading (frame) axes.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    tri = v[..., f, :]  # (..., F, 3, 3)
    fn = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])
    acc = np.zeros((v.shape[-2],) + v.shape[:-2] + (3,))  # vertex axis first for the scatter-add
    fn = np.moveaxis(fn, -2, 0)
    for corner in range(3):
        np.add.at(acc, f[:, corner], fn)
    acc = np.moveaxis(acc, 0, -2)
    length = np.linalg.norm(acc, axis=-1, keepdims=True)
    defined = length > 1e-30
    out = np.divide(acc, length, out=np.zeros_like(acc), where=defined)
    return np.where(defined, out, np.asarray(undefined, dtype=np.float64))
