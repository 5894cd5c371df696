"""Mesh reading, writing and topology checks, through trimesh (our own binary PLY through numpy).

Meshes are read with ``process=False`` and ``maintain_order=True``: vertices keep their file order and
are never merged, so vertex ``i`` of the file is vertex ``i`` of every frame and of every model.
Polygon faces (e.g. the quads of ICT-FaceKit) are triangulated once, on read, as trimesh does.
A *topology* is the vertex count plus the triangle list; :func:`faces_hash` names it.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import MeshError, TopologyError
from .ply_fast import read_binary_ply

MESH_SUFFIXES = (".obj", ".ply")


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh: ``vertices`` (N, 3) float64 and ``faces`` (F, 3) int64."""

    vertices: np.ndarray
    faces: np.ndarray

    @property
    def topology_hash(self) -> str:
        return faces_hash(self.faces, len(self.vertices))


def faces_hash(faces: np.ndarray, num_vertices: int) -> str:
    """A short, stable hash of a topology: the vertex count and the int32 triangle list."""
    h = hashlib.sha256()
    h.update(np.int64(num_vertices).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int32).tobytes())
    return h.hexdigest()[:16]


def check_vertices(vertices: np.ndarray, where: str) -> np.ndarray:
    """Reject vertex arrays that are not (..., 3) or that hold NaN/inf."""
    v = np.asarray(vertices)
    if v.ndim < 2 or v.shape[-1] != 3 or v.shape[-2] == 0:
        raise MeshError(f"{where}: vertices must have shape (N, 3) with N > 0, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise MeshError(f"{where}: vertices hold NaN or inf coordinates; fix or re-export the mesh")
    return v


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read an OBJ or PLY file without reordering or merging vertices; faces are triangulated.

    A binary triangle PLY as :func:`write_mesh` writes it (the bundled face) is read with numpy
    (:mod:`~facemotion_runtime.ply_fast`); everything else goes through trimesh, imported only then.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file {path} does not exist; give the path of an .obj or .ply file")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path} is not an .obj or .ply file; convert the mesh to OBJ or PLY")
    fast = read_binary_ply(path) if path.suffix.lower() == ".ply" else None
    if fast is not None:
        return _checked(path, *fast)
    import trimesh

    try:
        loaded = trimesh.load(path, process=False, maintain_order=True, skip_materials=True)
        if isinstance(loaded, trimesh.Scene):
            geoms = list(loaded.geometry.values())
            loaded = geoms[0] if len(geoms) == 1 else (trimesh.util.concatenate(geoms) if geoms else None)
    except Exception as exc:  # trimesh raises many types for malformed files
        raise MeshError(f"{path} could not be read as a mesh ({type(exc).__name__}: {exc}); "
                        "check that the file is a complete OBJ/PLY") from None
    vertices = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.empty((0, 3))), dtype=np.int64)
    return _checked(path, vertices, faces)


def _checked(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """The read arrays as a :class:`Mesh`, after the checks every reader shares."""
    if len(vertices) == 0:
        raise MeshError(f"{path} holds no vertices: it could not be read as a mesh; check that it is a complete OBJ/PLY")
    check_vertices(vertices, str(path))
    if faces.ndim != 2 or len(faces) == 0:
        raise MeshError(f"{path} holds no faces; facemotion needs a surface mesh, not a point cloud")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{path} has face indices outside its {len(vertices)} vertices; the file is corrupt")
    return Mesh(vertices, faces)


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Write an OBJ or PLY (binary) atomically, keeping vertex order."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"cannot write {path}: the format must be .obj or .ply")
    check_vertices(vertices, str(path))
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    data = mesh.export(file_type=suffix[1:], **({"include_normals": False} if suffix == ".obj" else {}))
    with atomic_path(path) as tmp:
        tmp.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def check_topology(mesh: Mesh, num_vertices: int, topology_hash: str | None = None,
                   what: str = "the mesh") -> None:
    """Raise :class:`TopologyError` unless ``mesh`` has ``num_vertices`` vertices and the given faces hash."""
    if len(mesh.vertices) != num_vertices:
        raise TopologyError(
            f"{what} has {len(mesh.vertices)} vertices but the model expects {num_vertices}; "
            "give a mesh in the model's topology (same vertices and faces as its template)")
    if topology_hash is not None and mesh.topology_hash != topology_hash:
        raise TopologyError(
            f"{what} has {num_vertices} vertices but different faces (hash {mesh.topology_hash}, model "
            f"expects {topology_hash}); give a mesh in the model's topology, with vertex order unchanged")
