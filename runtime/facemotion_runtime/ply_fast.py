"""A numpy-only reader for the binary PLY layout facemotion writes (the bundled ``face.ply``).

:func:`~facemotion_runtime.mesh_io.write_mesh` (trimesh's binary PLY export) writes
``format binary_little_endian 1.0``, ``element vertex N`` with float/double ``x y z`` (optionally more
scalar vertex properties), then ``element face F`` with one ``list uchar int vertex_indices`` property,
all triangles. :func:`read_binary_ply` reads exactly that with two ``np.frombuffer`` calls and returns
``None`` for anything else (ASCII, big-endian, other elements, polygons, truncated data), so the caller
falls back to trimesh. This keeps ``import trimesh`` (which pulls in scipy, ~1 s) off the cold start.
Vertices come back float64 (N, 3) in the file's units, faces int64 (F, 3).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

_SCALARS = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
            "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
            "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}
_END = b"end_header\n"
_FACE = ["list", "uchar", "int", "vertex_indices"]


def _header(data: bytes) -> tuple[list[list[str]], int] | None:
    """Header lines split into words, and the byte offset of the body; ``None`` if not a PLY header."""
    if not data.startswith(b"ply\n"):
        return None
    end = data.find(_END, 0, 1 << 16)
    if end < 0:
        return None
    try:
        lines = [line.split() for line in data[:end].decode("ascii").splitlines()]
    except UnicodeDecodeError:
        return None
    return [w for w in lines if w and w[0] not in ("comment", "obj_info")], end + len(_END)


def read_binary_ply(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """``(vertices (N, 3) float64, faces (F, 3) int64)`` of a binary little-endian triangle PLY, else ``None``."""
    data = Path(path).read_bytes()
    parsed = _header(data)
    if parsed is None:
        return None
    lines, body = parsed
    if lines[1:2] != [["format", "binary_little_endian", "1.0"]]:
        return None
    elements: list[tuple[str, int, list[list[str]]]] = []
    for words in lines[2:]:
        if words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements:
            elements[-1][2].append(words[1:])
        else:
            return None
    if [e[0] for e in elements] != ["vertex", "face"] or elements[1][2] != [_FACE]:
        return None
    (_, nv, vprops), (_, nf, _) = elements
    if any(len(p) != 2 or p[0] not in _SCALARS for p in vprops):
        return None
    vdt = np.dtype([(p[1], _SCALARS[p[0]]) for p in vprops])
    if vdt.names is None or not {"x", "y", "z"} <= set(vdt.names):
        return None
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,))])
    if len(data) != body + nv * vdt.itemsize + nf * fdt.itemsize:
        return None  # polygons (other list lengths) or trailing/truncated data: let trimesh decide
    v = np.frombuffer(data, vdt, nv, body)
    f = np.frombuffer(data, fdt, nf, body + nv * vdt.itemsize)
    if np.any(f["n"] != 3):
        return None
    vertices = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    return vertices, f["i"].astype(np.int64)
