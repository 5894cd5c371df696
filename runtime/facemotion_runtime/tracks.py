"""Reading landmark tracks (T, 68, 3) for :meth:`facemotion_runtime.FaceMotion.transfer`.

A source is one of

* an ``.npz`` with ``landmarks`` or ``track`` (T, k, 3) and optionally ``neutral`` (k, 3);
* a facemotion sequence ``.npz`` (``vertices`` (T, N, 3) + ``landmark_indices``);
* a folder of per-frame ``.obj``/``.ply`` meshes (sorted by name), read at the given landmark indices.

Values are returned as stored (their units are the caller's to state).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .mesh_io import MESH_SUFFIXES, read_mesh


def read_track(source: str | os.PathLike, landmark_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(track (T, k, 3), neutral (k, 3) or None)`` from a source file or folder."""
    path = Path(source)
    idx = np.asarray(landmark_indices, dtype=np.int64)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise InputError(f"{path} holds no .obj/.ply frames; give a folder of meshes or a track .npz")
        frames = []
        for f in files:
            v = read_mesh(f).vertices
            if idx.max() >= len(v):
                raise InputError(f"{f} has {len(v)} vertices, too few for the model's landmark indices; "
                                 "give frames in the model's topology or a landmark track .npz")
            frames.append(v[idx])
        return np.stack(frames), None
    if not path.is_file():
        raise InputError(f"source {path} does not exist; give a track .npz or a folder of meshes")
    if path.suffix.lower() != ".npz":
        raise InputError(f"source {path} is not an .npz or a folder of meshes")
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            neutral = z["neutral"] if "neutral" in keys else None
            for key in ("landmarks", "track"):
                if key in keys:
                    return np.asarray(z[key], dtype=np.float64), neutral
            if {"vertices", "landmark_indices"} <= keys:
                return np.asarray(z["vertices"][:, z["landmark_indices"]], dtype=np.float64), neutral
    except (OSError, ValueError, IndexError) as exc:
        raise InputError(f"{path} could not be read as a track .npz ({exc})") from None
    raise InputError(f"{path} has none of the arrays 'landmarks', 'track' or 'vertices'+'landmark_indices'; "
                     f"it has {', '.join(sorted(keys)) or 'nothing'}")
