"""Mesh hierarchy for S2D-Dec: quadric decimation levels, down/up-sampling maps and spirals.

Level 0 is the input mesh (N vertices); level ``l`` (1..levels) has about ``N / factor**l`` vertices.
* Down-sampling is a *selection*: level ``l+1`` keeps the vertices of level ``l`` that survive the
  quadric-error edge collapses of ``fast_simplification`` (read from its collapse history), at their
  original positions, with the decimated faces. ``down_idx[l]`` (N_{l+1},) int64 indexes level ``l``.
* Up-sampling puts each level-``l`` vertex at barycentric coordinates on the closest level-``l+1``
  triangle: ``up_idx[l]`` (N_l, 3) int64 into level ``l+1`` and ``up_w[l]`` (N_l, 3) float32, rows
  summing to 1 (at most 3 non-zeros; a kept vertex copies itself exactly).
* ``spirals[l]`` (N_l, spiral_length) int64, see :mod:`training.s2d.spirals`.

Everything is deterministic and cached as ``<cache>/hierarchy/<key>.npz`` where ``<cache>`` is
``$FACEMOTION_CACHE`` or ``~/.cache/facemotion`` and the key hashes the topology (``faces_hash``), the
vertex positions (decimation is geometric) and the settings. Units follow the input (mm).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.errors import MeshError
from facemotion_runtime.mesh_io import faces_hash

from training.cache import cache_root

from .spirals import extract_spirals

FORMAT_VERSION = 1
CANDIDATE_TRIANGLES = 64


@dataclass
class Hierarchy:
    """Arrays of a mesh hierarchy; lists are indexed by level (0 = full resolution)."""

    vertices: list[np.ndarray]  # levels+1 x (N_l, 3) float32
    faces: list[np.ndarray]  # levels+1 x (F_l, 3) int64
    spirals: list[np.ndarray]  # levels+1 x (N_l, L) int64
    down_idx: list[np.ndarray]  # levels x (N_{l+1},) int64 into level l
    up_idx: list[np.ndarray]  # levels x (N_l, 3) int64 into level l+1
    up_w: list[np.ndarray]  # levels x (N_l, 3) float32
    spiral_length: int = 9
    dilation: int = 1
    factor: int = 4
    topology_hash: str = ""

    @property
    def levels(self) -> int:
        return len(self.down_idx)

    @property
    def sizes(self) -> list[int]:
        return [len(v) for v in self.vertices]

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat ``name_level`` arrays (for ``np.savez`` / checkpoints)."""
        out: dict[str, np.ndarray] = {
            "meta": np.asarray([self.levels, self.spiral_length, self.dilation, self.factor, FORMAT_VERSION]),
            "topology_hash": np.asarray(self.topology_hash)}
        for name in ("vertices", "faces", "spirals", "down_idx", "up_idx", "up_w"):
            for lvl, arr in enumerate(getattr(self, name)):
                out[f"{name}_{lvl}"] = arr
        return out

    @classmethod
    def from_arrays(cls, arrays: dict) -> Hierarchy:
        levels, length, dilation, factor, _ = (int(x) for x in np.asarray(arrays["meta"]))

        def get(name: str, n: int) -> list[np.ndarray]:
            return [np.asarray(arrays[f"{name}_{lvl}"]) for lvl in range(n)]

        return cls(get("vertices", levels + 1), get("faces", levels + 1), get("spirals", levels + 1),
                   get("down_idx", levels), get("up_idx", levels), get("up_w", levels),
                   length, dilation, factor, str(np.asarray(arrays["topology_hash"])))


def hierarchy_key(vertices: np.ndarray, faces: np.ndarray, levels: int, factor: int,
                  spiral_length: int, dilation: int) -> str:
    """Cache key: topology hash + vertex positions (rounded to 1e-4) + settings + format version."""
    h = hashlib.sha256()
    h.update(faces_hash(faces, len(vertices)).encode())
    h.update(np.round(np.asarray(vertices, dtype=np.float64), 4).astype(np.float32).tobytes())
    h.update(np.asarray([levels, factor, spiral_length, dilation, FORMAT_VERSION], np.int64).tobytes())
    return h.hexdigest()[:20]


def decimate(vertices: np.ndarray, faces: np.ndarray, factor: int) -> tuple[np.ndarray, np.ndarray]:
    """One quadric decimation step keeping ~1/factor of the vertices.

    Returns ``down_idx`` (the kept vertices, indices into ``vertices``) and the coarse faces indexing
    ``down_idx``. Survivors are the vertices never collapsed into another one.
    """
    import fast_simplification

    n = len(vertices)
    referenced = np.unique(faces)
    target = max(4, int(round(len(faces) / factor)))
    _, coarse_faces, collapses = fast_simplification.simplify(
        np.asarray(vertices, np.float64), np.asarray(faces, np.int32), target_count=target,
        return_collapses=True)
    _, faces_r, mapping = fast_simplification.replay_simplification(
        np.asarray(vertices, np.float32), np.asarray(faces, np.int32), collapses)
    gone = np.zeros(n, bool)
    gone[collapses[:, 1]] = True
    gone[np.setdiff1d(np.arange(n), referenced)] = True
    survivors = np.flatnonzero(~gone)
    m = int(coarse_faces.max()) + 1 if len(coarse_faces) else 0
    down = np.full(m, -1, np.int64)
    ok = (mapping[survivors] >= 0) & (mapping[survivors] < m)
    down[mapping[survivors[ok]]] = survivors[ok]
    if (down < 0).any() or not np.array_equal(faces_r, coarse_faces):
        raise MeshError("quadric decimation returned an inconsistent collapse history; "
                        "check the mesh for duplicate or degenerate faces")
    return down, np.asarray(coarse_faces, np.int64)


def upsample_weights(fine: np.ndarray, coarse: np.ndarray, coarse_faces: np.ndarray,
                     kept: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric coordinates of each fine vertex on its closest coarse triangle.

    Candidates are the ``CANDIDATE_TRIANGLES`` coarse triangles with the nearest centroids; the closest
    point among them is projected to barycentric coordinates (clipped to >= 0, renormalised). Fine
    vertices listed in ``kept`` (``kept[j]`` is the fine index of coarse vertex ``j``) copy it exactly.
    """
    import trimesh
    from scipy.spatial import cKDTree

    tris = coarse[coarse_faces]  # (F, 3, 3)
    k = min(CANDIDATE_TRIANGLES, len(coarse_faces))
    _, cand = cKDTree(tris.mean(axis=1)).query(fine, k=k)
    cand = np.asarray(cand).reshape(len(fine), k)
    pts = np.repeat(fine, k, axis=0)
    closest = trimesh.triangles.closest_point(tris[cand.reshape(-1)], pts)
    dist = np.linalg.norm(closest - pts, axis=1).reshape(len(fine), k)
    area = np.linalg.norm(np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]), axis=1)
    dist[area[cand] <= 1e-9 * max(area.max(), 1e-30)] = np.inf  # never project onto degenerate triangles
    best = cand[np.arange(len(fine)), dist.argmin(axis=1)]
    proj = closest.reshape(len(fine), k, 3)[np.arange(len(fine)), dist.argmin(axis=1)]
    with np.errstate(divide="ignore", invalid="ignore"):
        bary = trimesh.triangles.points_to_barycentric(tris[best], proj)
    bary = np.nan_to_num(np.clip(bary, 0.0, None), nan=1.0 / 3.0)
    bary /= np.maximum(bary.sum(axis=1, keepdims=True), 1e-12)
    idx = coarse_faces[best].astype(np.int64)
    w = bary.astype(np.float32)
    if kept is not None:
        idx[kept] = np.arange(len(kept))[:, None]
        w[kept] = np.asarray([1.0, 0.0, 0.0], np.float32)
    return idx, w


def _build(vertices: np.ndarray, faces: np.ndarray, levels: int, factor: int, spiral_length: int,
           dilation: int) -> Hierarchy:
    verts = [np.asarray(vertices, np.float32)]
    fcs = [np.asarray(faces, np.int64)]
    downs, up_idx, up_w = [], [], []
    for _ in range(levels):
        down, cf = decimate(verts[-1], fcs[-1], factor)
        coarse = verts[-1][down]
        ui, uw = upsample_weights(verts[-1].astype(np.float64), coarse.astype(np.float64), cf, kept=down)
        downs.append(down)
        up_idx.append(ui)
        up_w.append(uw)
        verts.append(coarse)
        fcs.append(cf)
    spirals = [extract_spirals(f, len(v), spiral_length, dilation) for v, f in zip(verts, fcs)]
    return Hierarchy(verts, fcs, spirals, downs, up_idx, up_w, spiral_length, dilation, factor,
                     faces_hash(faces, len(vertices)))


def build_hierarchy(vertices: np.ndarray, faces: np.ndarray, levels: int = 4, factor: int = 4,
                    spiral_length: int = 9, dilation: int = 1, cache: bool = True) -> Hierarchy:
    """The (cached) hierarchy of a template mesh: ``vertices`` (N, 3) mm, ``faces`` (F, 3) int."""
    vertices = np.asarray(vertices, np.float64)
    faces = np.asarray(faces, np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"build_hierarchy needs vertices (N, 3) and triangles (F, 3), got "
                        f"{vertices.shape} and {faces.shape}; triangulate the mesh first")
    if len(faces) < 4 * factor ** levels:
        raise MeshError(f"a mesh of {len(faces)} triangles is too small for {levels} levels of factor "
                        f"{factor}; use fewer levels or a finer mesh")
    path = cache_root("hierarchy") / f"{hierarchy_key(vertices, faces, levels, factor, spiral_length, dilation)}.npz"
    if cache and path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return Hierarchy.from_arrays(dict(z))
        except (OSError, KeyError, ValueError):
            pass  # unreadable cache entry: rebuild it
    h = _build(vertices, faces, levels, factor, spiral_length, dilation)
    if cache:
        with atomic_path(path) as tmp:
            np.savez(tmp, **h.to_arrays())
    return h
