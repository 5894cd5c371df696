"""A numpy-only reader for the binary PLY that ships as ``models/face.ply`` (a cold-start experiment).

``FaceMotion.load()`` reads the bundled face through trimesh, whose import (it pulls in scipy) is most of
the cold start. This reader handles exactly the layout our writer (trimesh's binary PLY export) produces:
``binary_little_endian``, vertex ``x y z`` as float or double, faces as ``list uchar int`` triangles. The
benchmark times a cold start with it patched in, to show what the runtime would gain.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

_TYPES = {"float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8"}


def read_binary_ply(path: str | Path):
    """``Mesh`` (float64 vertices, int64 triangles) of a binary little-endian triangle PLY."""
    from facemotion_runtime.mesh_io import Mesh

    data = Path(path).read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ValueError(f"{path}: not a binary little-endian PLY")
    counts, props, current = {}, {"vertex": [], "face": []}, None
    for line in header:
        parts = line.split()
        if parts[:1] == ["element"]:
            current = parts[1]
            counts[current] = int(parts[2])
        elif parts[:1] == ["property"] and current in props:
            props[current].append(parts[1:])
    vdt = np.dtype([(p[-1], _TYPES[p[0]]) for p in props["vertex"]])
    if props["face"] != [["list", "uchar", "int", "vertex_indices"]] or vdt.names[:3] != ("x", "y", "z"):
        raise ValueError(f"{path}: unsupported PLY layout")
    nv, nf = counts["vertex"], counts["face"]
    v = np.frombuffer(data, vdt, nv, end)
    f = np.frombuffer(data, np.dtype([("n", "u1"), ("i", "<i4", (3,))]), nf, end + nv * vdt.itemsize)
    if np.any(f["n"] != 3):
        raise ValueError(f"{path}: only triangle faces are supported")
    verts = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    return Mesh(verts, f["i"].astype(np.int64))
