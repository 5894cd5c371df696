"""A numpy-only reader for the binary PLY layout facemotion writes (the bundled ``face.ply``).

:func:`~facemotion_runtime.mesh_io.write_mesh` (trimesh's binary PLY export) writes
``format binary_little_endian 1.0``, ``element vertex N`` with float/double ``x y z`` (optionally more
scalar vertex properties), then ``element face F`` with one ``list uchar int vertex_indices`` property,
all triangles. :func:`read_binary_ply` reads exactly that with two ``np.frombuffer`` calls and returns
``None`` for anything else (ASCII, big-endian, other elements, polygons, truncated data), so the caller
falls back to trimesh. This keeps ``import trimesh`` (which pulls in scipy, ~1 s) off the cold start.
Vertices come back float64 (N, 3) in the file's units, faces int64 (F, 3).

:func:`check_header` runs first on every PLY (ours or not): it refuses, with a one-line
:class:`~facemotion_runtime.errors.MeshError`, a header that declares one property twice or more
elements than the file's bytes can hold (a truncated file, or a header claiming 1e12 vertices), so no
reader allocates for counts the file cannot back.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import MeshError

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


_ASCII_MIN = 2  # bytes of the shortest ASCII value: a digit and a separator


def check_header(data: bytes, name: str) -> None:
    """Refuse a PLY whose header repeats a property or declares more elements than the body can hold."""
    parsed = _header(data)
    if parsed is None:
        return  # not a header we can read: trimesh reports it
    lines, body = parsed
    fmt = lines[1][1] if len(lines) > 1 and len(lines[1]) > 1 and lines[1][0] == "format" else "?"
    need, count, size, element, seen = 0, 0, 0, None, set()
    for words in lines[2:] + [["element", "<end>", "0"]]:
        if words[0] == "element" and len(words) == 3:
            if element is not None:
                need += count * max(size, 1)
            element, seen, size = words[1], set(), 0
            count = int(words[2]) if words[2].isdigit() else 0
        elif words[0] == "property" and element is not None and len(words) >= 3:
            prop = words[-1]
            if prop in seen:
                raise MeshError(f"{name}: its PLY header declares the {element} property '{prop}' twice; "
                                "fix the exporter or re-export the mesh")
            seen.add(prop)
            kind = words[2] if words[1] == "list" and len(words) == 5 else words[1]
            size += _ASCII_MIN if fmt == "ascii" else np.dtype(_SCALARS.get(kind, "u1")).itemsize
    if need > len(data) - body:
        raise MeshError(f"{name}: its PLY header declares elements needing at least {need} bytes, but the file "
                        f"holds {len(data) - body} after the header; the file is truncated or its header is wrong")


def read_binary_ply(source: bytes | str | os.PathLike) -> tuple[np.ndarray, np.ndarray] | None:
    """``(vertices (N, 3) float64, faces (F, 3) int64)`` of a binary little-endian triangle PLY, else ``None``.

    ``source`` is the file's bytes or its path.
    """
    data = source if isinstance(source, bytes) else Path(source).read_bytes()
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
    if any(len(p) != 2 or p[0] not in _SCALARS for p in vprops) or len({p[1] for p in vprops}) != len(vprops):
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
