"""Closest points on a triangle surface: triangle, barycentric weights, point (the ``[fit]`` extra).

A thin layer over trimesh's exact ``proximity.closest_point`` (an r-tree of the triangles; ``rtree`` is in
the ``[fit]`` extra), adding the barycentric weights, face normals and boundary tests the fitting needs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
