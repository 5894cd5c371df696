"""Mesh reading, writing and topology checks, through trimesh (our own binary PLY through numpy).

Meshes are read with ``process=False`` and ``maintain_order=True``: vertices keep their file order and
are never merged, so vertex ``i`` of the file is vertex ``i`` of every frame and of every model.
Polygon faces (e.g. the quads of ICT-FaceKit) are triangulated once, on read, as trimesh does.
A *topology* is the vertex count plus the triangle list; :func:`faces_hash` names it.
"""

from __future__ import annotations

import hashlib
import io
import os
import stat
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import MeshError, ModelError, TopologyError
from .ply_fast import check_header, read_binary_ply

MESH_SUFFIXES = (".obj", ".ply")
MAX_COORDINATE = 1e7  # |x| beyond this (mm: 10 km) is a unit or export error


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


def coordinate_peak(values: np.ndarray) -> float:
    """The largest ``|x|`` of a non-empty array: NaN if it holds a NaN, inf if an inf (no temporary of its size)."""
    return max(float(values.max()), -float(values.min()))


def check_decoded(frames: np.ndarray, source: str) -> None:
    """Raise :class:`ModelError` unless ``frames`` that ``source`` computed (a decoder, on a checked face) are
    finite and within :data:`MAX_COORDINATE`: the check a :class:`~.sequence.Sequence` makes of its vertices,
    made where the frames are computed (each worker on its own block, while it is in the caches)."""
    if not frames.size:
        return
    peak = coordinate_peak(frames)
    if not np.isfinite(peak) or peak > MAX_COORDINATE:
        found = "NaN or inf coordinates" if not np.isfinite(peak) else f"a coordinate of {peak:.3g}"
        raise ModelError(f"{source} produced {found} (beyond {MAX_COORDINATE:.0e} on a checked face); "
                         "reinstall facemotion-runtime or rebuild the models")


def check_vertices(vertices: np.ndarray, where: str) -> np.ndarray:
    """Reject vertex arrays that are not numeric (..., N, 3), N > 0, or that hold NaN/inf or absurd values.

    Every mesh -- read from a file or given as an array -- goes through here, so one problem gets one
    :class:`MeshError`. Coordinates beyond :data:`MAX_COORDINATE` (in any unit) are refused: they are a
    unit or export error, and their squares would overflow the normalisation to inf.
    """
    v = np.asarray(vertices)
    if v.dtype.kind not in "iuf" or v.ndim < 2 or v.shape[-1] != 3 or v.shape[-2] == 0:
        raise MeshError(f"{where}: vertices must be numbers of shape (N, 3) with N > 0, got {v.dtype} {v.shape}")
    peak = coordinate_peak(v)
    if not np.isfinite(peak):
        raise MeshError(f"{where}: vertices hold NaN or inf coordinates; fix or re-export the mesh")
    if peak > MAX_COORDINATE:
        raise MeshError(f"{where}: a coordinate reaches {peak:.3g}, beyond {MAX_COORDINATE:.0e}; "
                        "a face is about 200 mm across: check the units or the export")
    return v


def _regular_file(path: Path, what: str, error: type[Exception]) -> None:
    """Raise ``error`` unless ``path`` is an existing regular file (a folder or device gets its own message)."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise error(f"{what} {path} does not exist; give the path of a file") from None
    except OSError as exc:
        raise error(f"{what} {path} cannot be read ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise error(f"{what} {path} is a folder, not a file; give the path of a file")
    if not stat.S_ISREG(st.st_mode):
        raise error(f"{what} {path} is not a regular file (a device, pipe or socket); give the path of a file")


def read_mesh(path: str | os.PathLike) -> Mesh:
    """Read an OBJ or PLY file without reordering or merging vertices; faces are triangulated.

    The file is read once into memory and parsed by :func:`mesh_from_bytes`; nothing else is opened
    (an OBJ's ``mtllib`` or a PLY's texture are never followed).
    """
    path = Path(path)
    _regular_file(path, "mesh file", MeshError)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise MeshError(f"{path} is not an .obj or .ply file; convert the mesh to OBJ or PLY")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshError(f"mesh file {path} cannot be read ({exc.strerror})") from None
    return mesh_from_bytes(data, str(path))


def _obj_text(data: bytes) -> str:
    """An OBJ's text: UTF-8 (with or without BOM), else Latin-1, which decodes any byte (OBJ numbers are ASCII)."""
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return data.decode("latin-1")


def mesh_from_bytes(data: bytes, name: str) -> Mesh:
    """Parse the bytes of an OBJ or PLY (the format from ``name``'s suffix) as :func:`read_mesh` does.

    A binary triangle PLY as :func:`write_mesh` writes it (the bundled face) is read with numpy
    (:mod:`~facemotion_runtime.ply_fast`); everything else goes through trimesh, imported only then,
    from memory (so it resolves no other file).
    """
    suffix = Path(name).suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"{name} is not an .obj or .ply file; convert the mesh to OBJ or PLY")
    if suffix == ".ply":
        check_header(data, name)
        fast = read_binary_ply(data)
        if fast is not None:
            return _checked(name, *fast)
    import trimesh

    try:
        stream = io.StringIO(_obj_text(data)) if suffix == ".obj" else io.BytesIO(data)
        loaded = trimesh.load(stream, file_type=suffix[1:], process=False, maintain_order=True,
                              skip_materials=True)
        if isinstance(loaded, trimesh.Scene):
            geoms = list(loaded.geometry.values())
            loaded = geoms[0] if len(geoms) == 1 else (trimesh.util.concatenate(geoms) if geoms else None)
        vertices = np.asarray(getattr(loaded, "vertices", np.empty((0, 3))), dtype=np.float64)
        faces = np.asarray(getattr(loaded, "faces", np.empty((0, 3))), dtype=np.int64)
    except Exception as exc:  # trimesh raises many types for malformed files (MemoryError included)
        raise MeshError(f"{name} could not be read as a mesh ({type(exc).__name__}: {exc}); "
                        "check that the file is a complete OBJ/PLY") from None
    return _checked(name, vertices, faces)


def _checked(name: str, vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """The read arrays as a :class:`Mesh`, after the checks every reader shares."""
    if len(vertices) == 0:
        raise MeshError(f"{name} holds no vertices: it could not be read as a mesh; check that it is a complete OBJ/PLY")
    check_vertices(vertices, name)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise MeshError(f"{name} holds no faces; facemotion needs a surface mesh, not a point cloud")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshError(f"{name} has face indices outside its {len(vertices)} vertices; the file is corrupt")
    return Mesh(vertices, faces)


def write_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
               uv: np.ndarray | None = None) -> Path:
    """Write an OBJ or PLY (binary) atomically, keeping vertex order; ``uv`` (N, 2): per-vertex texture
    coordinates (OBJ ``vt``, PLY ``s``/``t``)."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise MeshError(f"cannot write {path}: the format must be .obj or .ply")
    check_vertices(vertices, str(path))
    visual = None if uv is None else trimesh.visual.TextureVisuals(uv=np.asarray(uv, dtype=np.float64))
    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False,
                           visual=visual)
    data = mesh.export(file_type=suffix[1:], **({"include_normals": False} if suffix == ".obj" else {}))
    if uv is not None and suffix == ".obj":  # no material file is written: drop trimesh's references to one
        data = "".join(line for line in data.splitlines(keepends=True) if not line.startswith(("mtllib", "usemtl")))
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
