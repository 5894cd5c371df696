"""The landmark-exact correction's weights ``W`` (N, K): screened harmonic functions of the mesh's uniform
graph Laplacian, 1 at their landmark and 0 at the others (scipy, build time only).

Column k solves ``(L + (h / length)^2 I) c = 0`` off the landmarks with ``c[landmarks] = e_k`` (``h`` the mean
edge length, mm), so every weight lies in [0, 1] and fades out over about ``length`` mm. Used by the bundle
build (:mod:`export.landmark_fit`, which also picks ``length``) and by the S2D evaluation's refinements
(:mod:`training.s2d.refine`, one correction per training split); the runtime only multiplies
(:class:`facemotion_runtime.landmark_fit.LandmarkFit`).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

DROP = 1e-4  # entries under this are zeroed in the shipped (float16) weights


def uniform_laplacian(faces: np.ndarray, num_vertices: int) -> sp.csr_matrix:
    """``L = D - A`` (N, N) of the mesh's edge graph."""
    f = np.asarray(faces, np.int64)
    e = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    e = e[e[:, 0] != e[:, 1]]
    a = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(num_vertices, num_vertices)).tocsr()
    return (sp.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()


def mean_edge_mm(vertices: np.ndarray, faces: np.ndarray) -> float:
    f = np.asarray(faces, np.int64)
    v = np.asarray(vertices, np.float64)
    return float(np.linalg.norm(v[f] - v[np.roll(f, 1, axis=1)], axis=-1).mean())


def correction_weights(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray,
                       length_mm: float) -> np.ndarray:
    """``W`` (N, K) float64 of the module docstring."""
    lm = np.asarray(landmarks, np.int64)
    n = len(vertices)
    q = uniform_laplacian(faces, n) + sp.identity(n) * (mean_edge_mm(vertices, faces) / float(length_mm)) ** 2
    free = np.ones(n, bool)
    free[lm] = False
    q = q.tocsr()
    w = np.zeros((n, len(lm)))
    w[lm, np.arange(len(lm))] = 1.0
    w[free] = -spla.splu(q[free][:, free].tocsc()).solve(np.asarray(q[free][:, lm].todense()))
    return w


def stored(w: np.ndarray) -> np.ndarray:
    """``w`` as it ships: float16, entries with |w| < :data:`DROP` zeroed."""
    return np.where(np.abs(w) < DROP, 0.0, w).astype(np.float16)
