"""Uniform graph Laplacian of displacement fields on a triangle mesh: roughness and a fixed smoothing stage.

* :class:`MeshLaplacian` (built once from the faces, numpy only): ``L d = d - mean of the neighbours' d``
  for ``(T, N, 3)`` fields, through a padded neighbour table (one gather per neighbour slot);
* :meth:`MeshLaplacian.roughness`: ``mean |L d| / mean |d|`` over the moving vertices (the measure of
  issue 14: the rig's own expressions score ~0.02, a lumpy decoded field more);
* :meth:`MeshLaplacian.smooth`: ``iterations`` explicit steps ``d <- d - step * L d`` (a low-pass filter
  that damps the shortest wavelengths fastest; the S2D decoder's smoothing stage, see
  :mod:`.decoders`).
"""

from __future__ import annotations

import numpy as np

CHUNK = 8  # frames per pass (keeps the gathered neighbours in cache)


class MeshLaplacian:
    """The uniform Laplacian of a mesh with ``num_vertices`` vertices and triangles ``faces`` (F, 3).

    ``table`` (N, K) lists each vertex's neighbours, padded with the index N (a zero row), and
    ``inverse_degree`` (N, 1) their count's inverse (0 for an isolated vertex, whose ``L d`` is 0).
    """

    def __init__(self, faces: np.ndarray, num_vertices: int):
        f = np.asarray(faces, np.int64).reshape(-1, 3)
        n = int(num_vertices)
        a, b = f.ravel(), np.roll(f, -1, axis=1).ravel()  # the three sides of every face
        keys = np.unique(np.concatenate([a * n + b, b * n + a]))  # both directions, sorted by vertex, once each
        both = np.stack([keys // n, keys % n], axis=1)
        both = both[both[:, 0] != both[:, 1]]
        degree = np.bincount(both[:, 0], minlength=n)
        slot = np.arange(len(both)) - np.repeat(np.cumsum(degree) - degree, degree)
        self.num_vertices = n
        self.table = np.full((n, max(int(degree.max(initial=0)), 1)), n, np.int64)
        self.table[both[:, 0], slot] = both[:, 1]
        self.inverse_degree = np.divide(1.0, degree, out=np.zeros(n), where=degree > 0).astype(np.float32)[:, None]
        self.isolated = degree == 0

    def neighbour_mean(self, d: np.ndarray) -> np.ndarray:
        """The mean of each vertex's neighbours' values, (T, N, 3) float32 of (T, N, 3) (0 if isolated)."""
        x = np.asarray(d, np.float32)
        out = np.empty_like(x)
        pad = np.zeros((min(CHUNK, len(x)), 1, 3), np.float32)
        for i in range(0, len(x), CHUNK):
            part = np.concatenate([x[i:i + CHUNK], pad[:len(x[i:i + CHUNK])]], axis=1)
            acc = part[:, self.table[:, 0]]  # K gathers of (chunk, N, 3): no (chunk, N, K, 3) temporary
            for k in range(1, self.table.shape[1]):
                acc += part[:, self.table[:, k]]
            out[i:i + CHUNK] = acc * self.inverse_degree
        return out

    def apply(self, d: np.ndarray) -> np.ndarray:
        """``L d`` (same shape, float32) of fields ``(N, 3)`` or ``(T, N, 3)``."""
        x = np.asarray(d, np.float32)
        single = x.ndim == 2
        x = x[None] if single else x
        out = x - self.neighbour_mean(x)
        out[:, self.isolated] = 0.0
        return out[0] if single else out

    def smooth(self, d: np.ndarray, iterations: int, step: float = 1.0) -> np.ndarray:
        """``iterations`` explicit Laplacian steps ``d <- d - step * L d`` (0 < step <= 1) of (T, N, 3), float32."""
        x = np.array(d, np.float32, copy=True)
        keep = np.float32(1.0 - step) if self.isolated.sum() == 0 else None
        for _ in range(int(iterations)):
            if keep is not None:  # d - step (d - mean) = (1 - step) d + step mean
                x = keep * x + np.float32(step) * self.neighbour_mean(x)
            else:
                x -= np.float32(step) * self.apply(x)
        return x

    def roughness(self, d: np.ndarray, moving: np.ndarray | None = None, threshold_mm: float = 0.1) -> np.ndarray:
        """Per frame ``mean |L d| / mean |d|`` over the moving vertices, (T,) float64 (or a float for (N, 3)).

        ``moving`` (T, N) bool: which vertices count (default: those that move more than ``threshold_mm``
        in ``d`` itself; pass the true field's mask to compare a decoded field with its truth).
        """
        x = np.asarray(d, np.float32)
        single = x.ndim == 2
        x = x[None] if single else x
        lap = np.linalg.norm(self.apply(x), axis=-1)
        mag = np.linalg.norm(x, axis=-1)
        m = mag > threshold_mm if moving is None else np.asarray(moving, bool).reshape(mag.shape)
        count = np.maximum(m.sum(axis=1), 1)
        out = ((lap * m).sum(axis=1) / count) / np.maximum((mag * m).sum(axis=1) / count, 1e-12)
        return float(out[0]) if single else out.astype(np.float64)
