"""Deformation transfer of expression displacements from the generic neutral to a subject's neutral.

Each vertex gets a local surface frame: its normal ``n`` (area-weighted, :func:`facemotion_runtime.normals.vertex_normals`), a tangent ``t`` (the edge to a
fixed neighbour, projected off the normal) and ``b = n x t``. A displacement ``d`` of the generic neutral
is written in the generic frame and re-expressed in the subject's frame, scaled by the ratio of local
scales (mean incident edge length)::

    d_subject = (s_subject / s_generic) * R_subject @ R_generic.T @ d_generic

so one (N, 3, 3) matrix per subject carries any number of frames: ``(T, N, 3) -> (T, N, 3)``, vectorised.
The map depends non-linearly on the subject's shape, so displacements of many subjects are *not* spanned
by the rig's linear shape space. Units: whatever the meshes are in (millimetres in facemotion).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from facemotion_runtime.normals import vertex_normals


def fixed_neighbours(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """For each vertex, the next corner of the first face it appears in (itself if isolated)."""
    corner = faces.reshape(-1)
    nxt = np.roll(faces, -1, axis=1).reshape(-1)
    first_vertex, first = np.unique(corner, return_index=True)
    out = np.arange(num_vertices)
    out[first_vertex] = nxt[first]
    return out


def mean_edge_length(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mean length of the edges incident to each vertex (N,); 0 for isolated vertices."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    length = np.linalg.norm(vertices[e[:, 0]] - vertices[e[:, 1]], axis=1)
    n = len(vertices)
    total = np.bincount(e[:, 0], length, n) + np.bincount(e[:, 1], length, n)
    degree = np.bincount(e[:, 0], minlength=n) + np.bincount(e[:, 1], minlength=n)
    return np.divide(total, degree, out=np.zeros(n), where=degree > 0)


def local_frames(vertices: np.ndarray, faces: np.ndarray, neighbours: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex frames (N, 3, 3) with columns (t, b, n), and a mask of vertices with a valid frame."""
    v = np.asarray(vertices, dtype=np.float64)
    n = vertex_normals(v, faces)
    e = v[neighbours] - v
    t = e - np.sum(e * n, axis=1, keepdims=True) * n
    tl = np.linalg.norm(t, axis=1, keepdims=True)
    ok = (tl[:, 0] > 1e-9) & (np.linalg.norm(n, axis=1) > 0.5)
    t = np.divide(t, tl, out=np.zeros_like(t), where=tl > 1e-9)
    b = np.cross(n, t)
    return np.stack([t, b, n], axis=-1), ok


def smoothing_operator(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """Row-stochastic averaging over each vertex and its 1-ring (N, N) sparse."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    rows = np.concatenate([e[:, 0], e[:, 1], np.arange(num_vertices)])
    cols = np.concatenate([e[:, 1], e[:, 0], np.arange(num_vertices)])
    a = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(num_vertices, num_vertices))
    a.data[:] = 1.0  # duplicate edges count once
    return sp.diags(1.0 / np.asarray(a.sum(axis=1)).ravel()) @ a


def nearest_rotations(m: np.ndarray) -> np.ndarray:
    """The rotation closest to each (N, 3, 3) matrix (polar decomposition, det +1)."""
    u, _, vt = np.linalg.svd(m)
    d = np.sign(np.linalg.det(u @ vt))
    u[:, :, 2] *= d[:, None]
    return u @ vt


class DeformationTransfer:
    """Carries displacements of ``generic`` (N, 3) onto other neutrals with the same faces."""

    def __init__(self, generic: np.ndarray, faces: np.ndarray, smoothing: int = 4):
        self.faces = np.asarray(faces, dtype=np.int64)
        self.smoothing = smoothing
        self.smoother = smoothing_operator(self.faces, len(generic))
        self.neighbours = fixed_neighbours(self.faces, len(generic))
        self.frames, self.ok = local_frames(generic, self.faces, self.neighbours)
        self.scale = mean_edge_length(np.asarray(generic, dtype=np.float64), self.faces)

    def matrices(self, subject: np.ndarray) -> np.ndarray:
        """The per-vertex maps (N, 3, 3) float32 from generic to ``subject`` displacements."""
        frames, ok = local_frames(subject, self.faces, self.neighbours)
        scale = mean_edge_length(np.asarray(subject, dtype=np.float64), self.faces)
        ratio = np.divide(scale, self.scale, out=np.ones_like(scale), where=self.scale > 0)
        rot = np.einsum("nij,nkj->nik", frames, self.frames)
        bad = ~(ok & self.ok)
        rot[bad] = np.eye(3)
        # single-edge frames are noisy where the surface folds (lip corners, eyelids): average the field
        # over a few rings, then take the nearest rotation again
        flat = rot.reshape(-1, 9)
        for _ in range(self.smoothing):
            flat = self.smoother @ flat
            ratio = self.smoother @ ratio
        rot = nearest_rotations(flat.reshape(-1, 3, 3)) if self.smoothing else rot
        return (rot * ratio[:, None, None]).astype(np.float32)

    @staticmethod
    def apply(matrices: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """Transferred displacements: (T, N, 3) (or (N, 3)) through ``matrices`` (N, 3, 3)."""
        d = np.asarray(deltas, dtype=np.float32)
        return np.einsum("nij,...nj->...ni", matrices, d, optimize=True)
