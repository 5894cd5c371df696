"""Non-rigid registration of a template mesh onto a target surface (the ``[fit]`` extra: scipy, rtree).

A Laplacian-regularised ICP on the template's vertex displacements ``u`` (N, 3), after a similarity:

    E(u) = sum_i w_i |x_i + u_i - c_i|^2  +  alpha |M u|^2  +  beta sum_l |x_l + u_l - t_l|^2

``c_i`` is the closest target point of the current vertex; ``w_i`` drops matches that are far, that face
the other way, or that land on the target's boundary (holes, a cropped back of the head), so those parts
of the template follow their neighbours; ``M`` is the template's edge-difference (membrane) operator, so
the displacement is smooth; ``t_l`` are the landmark targets. Each iteration is one sparse solve for the
three coordinates together (one LU factorisation). The stiffness ``alpha`` steps down a schedule
(:data:`SCHEDULE`) from nearly rigid to detailed; measured against trimesh's ``nricp_amberg`` in
``benchmarks/fit.py`` (docs/fit.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .fit_surface import Surface

#: (stiffness alpha, landmark weight beta, iterations), scaled to a unit edge length and vertex count
SCHEDULE: tuple[tuple[float, float, int], ...] = (
    (100.0, 10.0, 3), (30.0, 5.0, 3), (10.0, 2.0, 3), (3.0, 1.0, 3), (1.0, 0.5, 3), (0.3, 0.2, 3),
    (0.1, 0.1, 4),
)
NORMAL_COSINE = 0.5  # matches whose normals differ by more than 60 degrees are dropped


@dataclass
class Registration:
    """Registered template vertices (N, 3) and how well they sit on the target."""

    vertices: np.ndarray
    distances: np.ndarray  # (N,) to the target surface at the end
    matched: np.ndarray  # (N,) bool: had a valid target match in the last iteration


def edge_operator(faces: np.ndarray, num_vertices: int):
    """The (E, N) sparse edge-difference operator of a triangle mesh (each unique edge once)."""
    from scipy import sparse

    edges = np.unique(np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    rows = np.repeat(np.arange(len(edges)), 2)
    data = np.tile([1.0, -1.0], len(edges))
    return sparse.csr_matrix((data, (rows, edges.ravel())), shape=(len(edges), num_vertices)), edges


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals (N, 3)."""
    n = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    out = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(out, faces[:, k], n)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)


def register(vertices: np.ndarray, faces: np.ndarray, target: Surface, landmarks: np.ndarray | None = None,
             landmark_targets: np.ndarray | None = None, *, schedule=SCHEDULE, max_distance: float | None = None,
             progress=None) -> Registration:
    """Deform the template (``vertices``, ``faces``; already similarity-aligned) onto ``target``.

    ``landmarks`` are template vertex indices whose positions are pulled to ``landmark_targets``;
    ``max_distance`` (default: 5 % of the template's size) bounds a valid match.
    """
    from scipy import sparse
    from scipy.sparse.linalg import splu

    x0 = np.asarray(vertices, dtype=np.float64)
    n = len(x0)
    m_op, edges = edge_operator(faces, n)
    edge_len = float(np.median(np.linalg.norm(x0[edges[:, 0]] - x0[edges[:, 1]], axis=1)))
    mtm = (m_op.T @ m_op).tocsc() / edge_len**2  # unit-free stiffness
    size = float(np.linalg.norm(x0.max(0) - x0.min(0)))
    max_distance = 0.05 * size if max_distance is None else float(max_distance)
    has_lm = landmarks is not None and landmark_targets is not None and len(landmarks) > 0
    if has_lm:
        lm = np.asarray(landmarks, dtype=np.int64)
        lm_t = np.asarray(landmark_targets, dtype=np.float64)
        s_op = sparse.csr_matrix((np.ones(len(lm)), (np.arange(len(lm)), lm)), shape=(len(lm), n))
        sts = (s_op.T @ s_op).tocsc()
    u = np.zeros_like(x0)
    total = sum(it for *_, it in schedule)
    done = 0
    hits, ok = None, np.zeros(n, bool)
    for alpha, beta, iterations in schedule:
        for _ in range(iterations):
            x = x0 + u
            hits = target.nearest_fast(x)
            normals = vertex_normals(x, faces)
            cos = np.einsum("ij,ij->i", normals, target.face_normals[hits.triangles])
            direction = x - hits.points
            along = np.abs(np.einsum("ij,ij->i", direction, target.face_normals[hits.triangles]))
            on_edge = target.boundary_faces[hits.triangles] & (along < 0.95 * hits.distances)
            ok = (hits.distances < max_distance) & (cos > NORMAL_COSINE) & ~on_edge
            w = ok.astype(np.float64)
            a = alpha * mtm + sparse.diags(w + 1e-8)
            rhs = w[:, None] * (hits.points - x0)
            if has_lm:
                a = a + beta * sts * (n / len(lm)) / 100.0
                rhs = rhs + (beta * (n / len(lm)) / 100.0) * (s_op.T @ (lm_t - x0[lm]))
            u = splu(a.tocsc()).solve(rhs)
            done += 1
            if progress is not None:
                progress(done, total)
    x = x0 + u
    hits = target.nearest_fast(x)
    return Registration(x, hits.distances, ok)
