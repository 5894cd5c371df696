"""Closest points on a triangle surface: triangle, barycentric weights, point (the ``[fit]`` extra).

Two queries: :meth:`Surface.nearest`, exact, through trimesh's ``proximity.closest_point`` (an r-tree of
the triangles; ``rtree`` is in the ``[fit]`` extra), for the final correspondence; and
:meth:`Surface.nearest_fast`, for the registration's many iterations: the triangles around the
:data:`CANDIDATES` nearest vertices (scipy's cKDTree) tested exactly (:func:`closest_on_triangles`),
which is the exact closest point wherever the query is nearer the surface than its triangles are long.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CANDIDATES = 3  # nearest vertices whose triangles nearest_fast tests


def closest_on_triangles(points: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Barycentric weights (n, 3) of the closest point of triangle (a, b, c) to each point (Ericson 5.1.5)."""
    ab, ac = b - a, c - a
    ap, bp, cp = points - a, points - b, points - c
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        t_ab, t_ac = d1 / (d1 - d3), d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    out = np.stack([1 - v - w, v, w], axis=1)
    zero = np.zeros_like(t_ab)
    regions = [  # (mask, weights); the masks are disjoint Voronoi regions, the interior is the default
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), (1 - t_ab, t_ab, zero)),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), (1 - t_ac, zero, t_ac)),
        ((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0), (zero, 1 - t_bc, t_bc)),
        ((d1 <= 0) & (d2 <= 0), (zero + 1, zero, zero)),
        ((d3 >= 0) & (d4 <= d3), (zero, zero + 1, zero)),
        ((d6 >= 0) & (d5 <= d6), (zero, zero, zero + 1)),
    ]
    for mask, weights in regions:
        out[mask] = np.stack(weights, axis=1)[mask]
    out[~np.all(np.isfinite(out), axis=1)] = (1.0, 0.0, 0.0)  # degenerate triangles
    return out


def vertex_faces(faces: np.ndarray, num_vertices: int) -> np.ndarray:
    """The triangles around each vertex, padded with -1: (num_vertices, max valence)."""
    flat = faces.ravel()
    order = np.argsort(flat, kind="stable")
    counts = np.bincount(flat, minlength=num_vertices)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    out = np.full((num_vertices, max(1, int(counts.max(initial=1)))), -1, dtype=np.int64)
    out[flat[order], np.arange(len(flat)) - np.repeat(start, counts)] = order // 3
    return out


@dataclass
class Hits:
    """Closest points: ``points`` (n, 3), ``triangles`` (n,), ``barycentric`` (n, 3), ``distances`` (n,)."""

    points: np.ndarray
    triangles: np.ndarray
    barycentric: np.ndarray
    distances: np.ndarray


TIE_DISTANCE = 0.001  # fraction of the surface's size within which a better-facing triangle beats a closer one
FACING_COSINE = 0.9  # points whose hit triangle is tilted more than this from their normal are re-checked


class Surface:
    """A triangle mesh prepared for closest-point queries."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import trimesh

        self.mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int64), process=False)
        self.vertices, self.faces = self.mesh.vertices.view(np.ndarray), self.mesh.faces.view(np.ndarray)
        self.face_normals = np.asarray(self.mesh.face_normals)
        edges = np.sort(self.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        _, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
        #: triangles with an edge on the boundary (a hole, a crop)
        self.boundary_faces = (counts[inverse.ravel()] == 1).reshape(-1, 3).any(axis=1)
        self._tree = self._around = None

    def nearest_fast(self, points: np.ndarray) -> Hits:
        """Closest points among the triangles around the nearest vertices (see the module docstring)."""
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.vertices)
            self._around = vertex_faces(self.faces, len(self.vertices))
        points = np.asarray(points, dtype=np.float64)
        _, nn = self._tree.query(points, k=min(CANDIDATES, len(self.vertices)))
        cand = self._around[nn.reshape(len(points), -1)].reshape(len(points), -1)
        rows, cols = np.nonzero(cand >= 0)
        tri = cand[rows, cols]
        corners = self.vertices[self.faces[tri]]
        bary = closest_on_triangles(points[rows], corners[:, 0], corners[:, 1], corners[:, 2])
        q = np.einsum("ij,ijk->ik", bary, corners)
        d2 = ((points[rows] - q) ** 2).sum(1)
        order = np.lexsort((d2, rows))  # per point, the closest candidate first
        first = order[np.concatenate([[True], rows[order][1:] != rows[order][:-1]])]
        return Hits(q[first], tri[first], bary[first], np.sqrt(d2[first]))

    def nearest(self, points: np.ndarray, normals: np.ndarray | None = None) -> Hits:
        """The closest surface point of each of ``points`` (n, 3).

        With ``normals`` (n, 3), a point whose closest triangle is tilted from its normal takes the
        best-facing triangle among those about as close (within :data:`TIE_DISTANCE` of the size): so
        where two sheets touch (closed lips), each side follows its own sheet.
        """
        from trimesh.proximity import closest_point
        from trimesh.triangles import points_to_barycentric

        points = np.asarray(points, dtype=np.float64)
        q, d, tri = closest_point(self.mesh, points)
        q, d, tri = np.asarray(q), np.asarray(d), np.asarray(tri, dtype=np.int64)
        if normals is not None:
            self._prefer_facing(points, normals, q, d, tri)
        bary = points_to_barycentric(self.vertices[self.faces[tri]], q)
        bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3), 0.0, 1.0)
        bary /= bary.sum(axis=1, keepdims=True)
        return Hits(np.asarray(q), tri, bary, np.asarray(d))

    def _prefer_facing(self, points, normals, q, d, tri) -> None:
        """In place: where the hit triangle's normal differs from the point's, the best-facing about-as-close one."""
        from trimesh.proximity import nearby_faces
        from trimesh.triangles import closest_point as on_triangles

        cos = np.einsum("ij,ij->i", normals, self.face_normals[tri])
        check = np.nonzero(cos < FACING_COSINE)[0]
        if len(check) == 0:
            return
        tol = TIE_DISTANCE * float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))
        cands = nearby_faces(self.mesh, points[check])
        rows = np.repeat(check, [len(c) for c in cands])
        faces = np.concatenate([np.asarray(c, dtype=np.int64) for c in cands])
        cq = on_triangles(self.vertices[self.faces[faces]], points[rows])
        cd = np.linalg.norm(cq - points[rows], axis=1)
        near = cd <= d[rows] + tol
        rows, faces, cq, cd = rows[near], faces[near], cq[near], cd[near]
        ccos = np.einsum("ij,ij->i", normals[rows], self.face_normals[faces])
        order = np.lexsort((-ccos, rows))  # per point: the best-facing near triangle first
        first = order[np.concatenate([[True], rows[order][1:] != rows[order][:-1]])]
        r, better = rows[first], ccos[first] > cos[rows[first]]
        q[r[better]], d[r[better]], tri[r[better]] = cq[first][better], cd[first][better], faces[first][better]
