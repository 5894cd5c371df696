"""Readers of 4D face datasets on disk into :class:`~training.data.dataset.FaceData` (millimetres).

Layouts
-------
* **CoMA** (:func:`read_coma`): ``root/<subject>/<expression>/<expression>.<frame:06d>.ply``, one PLY per
  frame, in metres. One :class:`Take` per subject/expression.
* **Any folder of per-frame meshes** (:func:`read_mesh_folder`): ``root/*.ply|*.obj``, ordered naturally
  by the last number in each file name (``f2`` before ``f10``). One take.
* **VOCASET**: see :mod:`training.data.readers_vocaset`.

Conventions shared by the readers
---------------------------------
* Units: CoMA and VOCASET files are metres and are converted to mm (x1000). A ``units.txt`` at the
  dataset root holding ``m``, ``cm`` or ``mm`` overrides the layout's default.
* Landmarks are vertex indices: the ``landmarks=`` argument, else ``landmarks.json`` at the root (a list
  of indices, or an object with a ``"multi_pie_68"`` or ``"landmarks"`` list).
* Subject neutral (CoMA): the first frame of the subject's take labelled ``neutral`` if there is one,
  else the first frame of its first take (expressions in natural order). CoMA sequences start at rest,
  so the first frame is the subject's neutral up to capture noise.
* Vertex order is kept (:func:`facemotion_runtime.mesh_io.read_mesh`): vertex ``i`` is vertex ``i`` of every
  frame. Faces come from the first mesh read.
* A malformed dataset raises a :class:`DatasetError` subclass whose message names the file or folder:
  :class:`EmptyDatasetError`, :class:`MissingFramesError` (a gap in the frame numbers),
  :class:`VertexCountError` (frames with different vertex counts), :class:`BadFileError`.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from facemotion_runtime.errors import FaceMotionError, MeshError
from facemotion_runtime.mesh_io import MESH_SUFFIXES, read_mesh
from facemotion_runtime.units import UNITS
from tqdm.auto import tqdm

from .dataset import FaceData, Take


class DatasetError(FaceMotionError):
    """A dataset folder is malformed; the message names the file and the fix."""


class EmptyDatasetError(DatasetError):
    """A dataset, subject or sequence folder holds nothing to read."""


class MissingFramesError(DatasetError):
    """The frame numbers of a sequence have a gap."""


class VertexCountError(DatasetError):
    """Frames (or a frame and a template) have different vertex counts."""


class BadFileError(DatasetError):
    """A dataset file is unreadable or holds the wrong kind of content."""


def natural_key(name: str) -> list:
    """Sort key ordering embedded numbers numerically: ``a2 < a10``."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def frame_number(path: Path) -> int | None:
    """The last integer in a file's stem (``smile.000012.ply`` -> 12), or None."""
    nums = re.findall(r"\d+", path.stem)
    return int(nums[-1]) if nums else None


def folder_unit_scale(root: Path, default: str) -> tuple[float, str]:
    """Factor to millimetres for ``root``: its ``units.txt`` if present, else ``default``."""
    unit = default
    f = root / "units.txt"
    if f.is_file():
        unit = f.read_text().strip().lower()
        if unit not in UNITS:
            raise BadFileError(f"{f} says units '{unit}'; write one of {', '.join(UNITS)}")
    return UNITS[unit], unit


def load_landmarks(root: Path, landmarks: Sequence[int] | np.ndarray | None, num_vertices: int) -> np.ndarray:
    """Landmark vertex indices from the argument or ``root/landmarks.json``, checked against the mesh."""
    where = "the landmarks argument"
    if landmarks is None:
        f = root / "landmarks.json"
        if not f.is_file():
            raise DatasetError(f"no landmarks for {root}: pass landmarks=<68 vertex indices> or write "
                               f"{f} (a JSON list of vertex indices)")
        where = str(f)
        try:
            landmarks = json.loads(f.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise BadFileError(f"{f} is not valid JSON ({exc}); write a list of vertex indices") from None
        if isinstance(landmarks, dict):
            landmarks = landmarks.get("multi_pie_68", landmarks.get("landmarks"))
    try:
        idx = np.asarray(landmarks, dtype=np.int64)
    except (TypeError, ValueError):
        raise BadFileError(f"{where} is not a list of integer vertex indices") from None
    if idx.ndim != 1 or len(idx) == 0:
        raise BadFileError(f"{where} must be a flat list of vertex indices, got shape {idx.shape}")
    if idx.min() < 0 or idx.max() >= num_vertices:
        raise BadFileError(f"{where} has indices outside the meshes' {num_vertices} vertices; "
                           "use indices of this topology")
    return idx


def mesh_files(folder: Path) -> list[Path]:
    """The OBJ/PLY files of ``folder`` in natural order; checks that frame numbers have no gap."""
    files = sorted((p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES),
                   key=lambda p: natural_key(p.name))
    if not files:
        raise EmptyDatasetError(f"{folder} holds no .ply/.obj frames; point the reader at a sequence folder")
    nums = [frame_number(p) for p in files]
    if all(n is not None for n in nums):
        order = np.argsort(nums, kind="stable")
        files = [files[i] for i in order]
        nums = sorted(nums)
        if len(set(nums)) != len(nums):
            dup = next(n for n in nums if nums.count(n) > 1)
            raise MissingFramesError(f"{folder} has two files for frame {dup}; keep one file per frame")
        gaps = np.flatnonzero(np.diff(nums) != 1)
        if len(gaps):
            a, b = nums[gaps[0]], nums[gaps[0] + 1]
            raise MissingFramesError(f"{folder} is missing frames {a + 1}..{b - 1} (after {files[gaps[0]].name}); "
                                     "restore them or cut the sequence before the gap")
    return files


def read_frames(files: list[Path], scale: float, num_vertices: int | None = None,
                progress: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read per-frame meshes into vertices (T, N, 3) float32 mm and the first mesh's faces."""
    frames: list[np.ndarray] = []
    faces = None
    for f in tqdm(files, desc=files[0].parent.name, leave=False, disable=not progress):
        try:
            mesh = read_mesh(f)
        except MeshError as exc:
            raise BadFileError(str(exc)) from None
        n = num_vertices if num_vertices is not None else (len(frames[0]) if frames else None)
        if n is not None and len(mesh.vertices) != n:
            raise VertexCountError(f"{f} has {len(mesh.vertices)} vertices but the other frames have {n}; "
                                   "every frame of a dataset must share one topology")
        if faces is None:
            faces = mesh.faces
        frames.append(mesh.vertices)
    return (np.stack(frames) * scale).astype(np.float32), faces


def _subfolders(folder: Path, keep: Sequence[str] | None, what: str) -> list[Path]:
    subs = sorted((p for p in folder.iterdir() if p.is_dir()), key=lambda p: natural_key(p.name))
    if keep is not None:
        missing = sorted(set(keep) - {p.name for p in subs})
        if missing:
            raise EmptyDatasetError(f"{folder} has no {what} folder(s) {', '.join(missing)}; "
                                    f"it has {', '.join(p.name for p in subs) or 'none'}")
        subs = [p for p in subs if p.name in keep]
    if not subs:
        raise EmptyDatasetError(f"{folder} holds no {what} folders; expected root/<subject>/<expression>/*.ply")
    return subs


def read_coma(root: str | os.PathLike, subjects: Sequence[str] | None = None,
              expressions: Sequence[str] | None = None, landmarks: Sequence[int] | np.ndarray | None = None,
              frame_step: int = 1) -> FaceData:
    """Read a CoMA-layout dataset: one take per subject/expression, every ``frame_step``-th frame.

    ``subjects`` / ``expressions`` restrict what is read (names of the folders). A subject missing one
    of the requested expressions is read without it; a requested name absent everywhere is an error.
    """
    root = Path(root)
    if not root.is_dir():
        raise EmptyDatasetError(f"CoMA root {root} is not a folder; give the folder holding one folder per subject")
    if frame_step < 1:
        raise ValueError("frame_step must be >= 1")
    scale, _ = folder_unit_scale(root, "m")
    subject_dirs = _subfolders(root, subjects, "subject")
    takes: list[Take] = []
    neutrals: dict[str, np.ndarray] = {}
    faces = None
    n_vertices = None
    seen_expr: set[str] = set()
    for sdir in tqdm(subject_dirs, desc="CoMA subjects"):
        expr_dirs = [p for p in sorted(sdir.iterdir(), key=lambda p: natural_key(p.name)) if p.is_dir()
                     and (expressions is None or p.name in expressions)]
        if not expr_dirs:
            raise EmptyDatasetError(f"{sdir} holds no expression folders"
                                    + (f" among {', '.join(expressions)}" if expressions else "")
                                    + "; expected root/<subject>/<expression>/<expression>.<frame>.ply")
        subject_takes = []
        for edir in expr_dirs:
            files = mesh_files(edir)[::frame_step]
            verts, f = read_frames(files, scale, n_vertices)
            if faces is None:
                faces, n_vertices = f, verts.shape[1]
            subject_takes.append(Take(sdir.name, edir.name, verts))
            seen_expr.add(edir.name)
        neutral_take = next((t for t in subject_takes if t.label == "neutral"), subject_takes[0])
        neutrals[sdir.name] = neutral_take.vertices[0].copy()
        takes += subject_takes
    if expressions is not None and set(expressions) - seen_expr:
        raise EmptyDatasetError(f"no subject of {root} has expression(s) "
                                f"{', '.join(sorted(set(expressions) - seen_expr))}")
    lm = load_landmarks(root, landmarks, n_vertices)
    return FaceData(faces, lm, neutrals, takes, "mm", f"coma:{root}")


def read_mesh_folder(root: str | os.PathLike, subject: str = "s0", label: str | None = None,
                     landmarks: Sequence[int] | np.ndarray | None = None, units: str | None = None,
                     frame_step: int = 1) -> FaceData:
    """Read one folder of per-frame meshes as one take of ``subject`` (label: the folder's name).

    The subject's neutral is the first frame. ``units`` (``m``/``cm``/``mm``) defaults to the folder's
    ``units.txt``, else millimetres.
    """
    root = Path(root)
    if not root.is_dir():
        raise EmptyDatasetError(f"{root} is not a folder; give a folder of per-frame .ply/.obj meshes")
    if units is not None and units not in UNITS:
        raise ValueError(f"units must be one of {', '.join(UNITS)}, got {units!r}")
    scale = UNITS[units] if units is not None else folder_unit_scale(root, "mm")[0]
    verts, faces = read_frames(mesh_files(root)[::frame_step], scale, progress=True)
    lm = load_landmarks(root, landmarks, verts.shape[1])
    take = Take(subject, label or root.name, verts)
    return FaceData(faces, lm, {subject: verts[0].copy()}, [take], "mm", f"folder:{root}")
