"""Ground-truth meshes for the fitting benchmark: ICT-FaceKit identities, re-meshed, with known correspondence.

* :class:`ICT`: the neutral (mm), its triangles, the 68 landmarks and the identity modes
  read from ``../shared/data/ict-face`` (never copied into the repo);
* :func:`identity`: neutral + identity modes weighted by N(0, 1) coefficients (one seed, one head);
* :func:`remeshings`: the head re-meshed to other topologies (decimated, subdivided, re-triangulated,
  with holes and a cropped back of the head), each vertex on (or, when decimated, near) the head;
* :func:`bundle_animation`: the ``neutral -> mouth_open -> high_smile`` sequence through the bundle's
  own pipeline (``FaceMotion.generate``), on a neutral in the ICT topology.
"""

from __future__ import annotations

import json
from functools import cached_property
from pathlib import Path

import numpy as np
from facemotion_runtime.mesh_io import read_mesh

REPO = Path(__file__).resolve().parents[1]
ICT_DIR = REPO.parent / "shared" / "data" / "ict-face"
CM = 10.0  # ICT-FaceKit is in cm
SEQUENCE = ("neutral", "mouth_open", "high_smile")
FRAMES = 10  # per transition: 19 frames


class ICT:
    """The ICT-FaceKit neutral, landmarks and identity modes, in mm."""

    def __init__(self, directory: Path = ICT_DIR):
        self.dir = Path(directory)
        m = read_mesh(self.dir / "neutral.obj")
        self.neutral, self.faces = m.vertices * CM, np.asarray(m.faces)
        self.landmarks = np.asarray(json.loads((self.dir / "landmarks.json").read_text())["multi_pie_68"])

    def delta(self, path: Path) -> np.ndarray:
        return read_mesh(path).vertices * CM - self.neutral

    @cached_property
    def identity_modes(self) -> np.ndarray:
        files = sorted((self.dir / "identities").glob("identity*.obj"))
        return np.stack([self.delta(p) for p in files])


def identity(ict: ICT, seed: int) -> np.ndarray:
    """A head (N, 3) mm: the neutral plus the identity modes weighted by N(0, 1) coefficients."""
    c = np.random.default_rng(seed).standard_normal(len(ict.identity_modes))
    return ict.neutral + np.einsum("k,knj->nj", c, ict.identity_modes)


def bundle_animation(fm, frames: int = FRAMES, seed: int = 0):
    """``animate(neutral (N, 3)) -> (T, N, 3)``: ``FaceMotion.generate`` of :data:`SEQUENCE` on a neutral in
    the bundle's (ICT) topology."""
    from facemotion_runtime.mesh_io import Mesh

    def animate(neutral: np.ndarray) -> np.ndarray:
        return fm.generate(list(SEQUENCE), mesh=Mesh(np.asarray(neutral), fm.face.faces), seed=seed,
                           frames=frames).vertices.astype(np.float64)

    return animate


def _flip_edges(vertices: np.ndarray, faces: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Re-triangulate: flip the shared diagonal of a random set of disjoint adjacent triangle pairs."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    rng = np.random.default_rng(seed)
    pairs, edges, unshared = mesh.face_adjacency, mesh.face_adjacency_edges, mesh.face_adjacency_unshared
    order = rng.permutation(len(pairs))[: int(fraction * len(pairs))]
    used = np.zeros(len(faces), bool)
    out = faces.copy()
    for i in order:  # benchmark set-up, not a hot path
        a, b = pairs[i]
        if used[a] or used[b]:
            continue
        (e0, e1), (u0, u1) = edges[i], unshared[i]
        new = np.array([[u0, u1, e0], [u1, u0, e1]])
        n_old = mesh.face_normals[a]
        for k in range(2):
            n = np.cross(vertices[new[k, 1]] - vertices[new[k, 0]], vertices[new[k, 2]] - vertices[new[k, 0]])
            if n @ n_old < 0:
                new[k] = new[k, ::-1]
        out[a], out[b] = new
        used[a] = used[b] = True
    return out


def _crop_and_holes(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cut the back of the head off (behind the ears) and punch holes (radius 8 mm) in both cheeks and
    the forehead; ``landmarks`` are the 68 landmark points (mm) the holes are placed by."""
    c = vertices[faces].mean(1)
    z0, z1 = vertices[:, 2].min(), vertices[:, 2].max()
    keep = c[:, 2] > z0 + 0.45 * (z1 - z0)
    brow = landmarks[[19, 24]].mean(0)
    centres = [(landmarks[2] + landmarks[31]) / 2, (landmarks[14] + landmarks[35]) / 2,
               brow + 0.6 * (brow - landmarks[33])]
    for centre in centres:
        on_surface = vertices[np.argmin(np.linalg.norm(vertices - centre, axis=1))]
        keep &= np.linalg.norm(c - on_surface, axis=1) > 8.0
    f = faces[keep]
    used = np.unique(f)
    remap = np.full(len(vertices), -1)
    remap[used] = np.arange(len(used))
    return vertices[used], remap[f]


def remeshings(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray, seed: int = 0,
               large: bool = True) -> dict:
    """name -> (vertices, faces): the head in other topologies (``landmarks``: its 68 landmark indices)."""
    import fast_simplification
    import trimesh

    def decimate(reduction):
        v, f = fast_simplification.simplify(vertices.astype(np.float32), faces.astype(np.int32),
                                            target_reduction=reduction)
        return np.asarray(v, np.float64), np.asarray(f, np.int64)

    out = {"decimated_50": decimate(0.5), "decimated_80": decimate(0.8),
           "retriangulated": (vertices.copy(), _flip_edges(vertices, faces, 0.6, seed))}
    out["holes_cropped"] = _crop_and_holes(*out["decimated_50"], vertices[landmarks])
    if large:
        v, f = trimesh.remesh.subdivide(vertices, faces)
        out["subdivided"] = (np.asarray(v), np.asarray(f))
    return out


def subdivided_to(vertices: np.ndarray, faces: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Subdivide (all triangles, then the front ones) until the mesh has at least ``count`` vertices."""
    import trimesh

    v, f = trimesh.remesh.subdivide(vertices, faces)
    while len(v) < count:
        front = np.argsort(-np.asarray(v)[f].mean(1)[:, 2])[: int((count - len(v)) / 1.4) + 1]
        v, f = trimesh.remesh.subdivide(v, f, face_index=front)
    return np.asarray(v), np.asarray(f)
