"""Reading landmark tracks (T, k, 3) for :meth:`facemotion_runtime.FaceMotion.transfer`.

A source is one of

* an ``.npz`` with ``landmarks`` or ``track`` (T, k, 3) and optionally ``neutral`` (k, 3);
* a facemotion sequence ``.npz`` (``vertices`` (T, N, 3) + ``landmark_indices`` (k,) in [0, N));
* a folder of per-frame ``.obj``/``.ply`` meshes (sorted by name), read at the given landmark indices.

Values are returned as stored (their units are the caller's to state). A source is untrusted: the
archive is read by :mod:`~facemotion_runtime.safe_npz` (sizes checked before loading), every array's
dtype and shape are checked, and each problem raises :class:`~facemotion_runtime.errors.InputError`
(a bad frame mesh :class:`~facemotion_runtime.errors.MeshError`) naming the file.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError
from .mesh_io import MESH_SUFFIXES, read_mesh
from .safe_npz import load_arrays

_KEYS = ("landmarks", "track", "neutral", "vertices", "landmark_indices")


def _numbers(a: np.ndarray, path: Path, key: str, shape: tuple) -> np.ndarray:
    """``a`` as float64 if it is numeric with ``shape`` (``None`` = any length), else :class:`InputError`."""
    ok = a.dtype.kind in "iuf" and a.ndim == len(shape) and all(w is None or s == w for s, w in zip(a.shape, shape))
    if not ok or (shape and shape[0] is None and len(a) == 0):
        want = ", ".join("T" if w is None else str(w) for w in shape)
        raise InputError(f"{path}: '{key}' must be numbers of shape ({want}), got {a.dtype} {a.shape}")
    return a.astype(np.float64)


def _from_folder(path: Path, idx: np.ndarray) -> np.ndarray:
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    if not files:
        raise InputError(f"{path} holds no .obj/.ply frames; give a folder of meshes or a track .npz")
    frames, count = [], None
    for f in files:
        v = read_mesh(f).vertices
        if idx.max() >= len(v):
            raise InputError(f"{f} has {len(v)} vertices, too few for the model's landmark indices; "
                             "give frames in the model's topology or a landmark track .npz")
        if count is not None and len(v) != count:
            raise InputError(f"{f} has {len(v)} vertices, the frames before it {count}; all frames of a source "
                             "folder must share one topology")
        count = len(v)
        frames.append(v[idx])
    return np.stack(frames)


def read_track(source: str | os.PathLike, landmark_indices: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """``(track (T, k, 3), neutral (k, 3) or None)`` from a source file or folder; k = len(landmark_indices)."""
    path = Path(source)
    idx = np.asarray(landmark_indices, dtype=np.int64)
    k = len(idx)
    if path.is_dir():
        return _from_folder(path, idx), None
    if not path.exists():
        raise InputError(f"source {path} does not exist; give a track .npz or a folder of meshes")
    if not path.is_file():
        raise InputError(f"source {path} is not a regular file (a device, pipe or socket); give a track .npz")
    if path.suffix.lower() != ".npz":
        raise InputError(f"source {path} is not an .npz or a folder of meshes")
    z = load_arrays(path, _KEYS)
    neutral = _numbers(z["neutral"], path, "neutral", (k, 3)) if "neutral" in z else None
    for key in ("landmarks", "track"):
        if key in z:
            return _numbers(z[key], path, key, (None, k, 3)), neutral
    if {"vertices", "landmark_indices"} <= set(z):
        vertices = _numbers(z["vertices"], path, "vertices", (None, None, 3))
        li = z["landmark_indices"]
        if li.dtype.kind not in "iu" or li.shape != (k,):
            raise InputError(f"{path}: 'landmark_indices' must be {k} integers, got {li.dtype} {li.shape}")
        if li.min() < 0 or li.max() >= vertices.shape[1]:
            raise InputError(f"{path}: 'landmark_indices' must lie in [0, {vertices.shape[1]}) (its vertices), "
                             f"got values from {li.min()} to {li.max()}")
        return vertices[:, li.astype(np.int64)], neutral
    found = ", ".join(sorted(z)) or "none of them"
    raise InputError(f"{path} has none of the arrays 'landmarks', 'track' or 'vertices'+'landmark_indices' "
                     f"(of those it has {found})")
