"""VOCASET reader: speech sequences of FLAME meshes (5023 vertices) into :class:`FaceData` (mm).

Layout (the files of the VOCASET release, metres)::

    root/data_verts.npy        (F_total, N, 3) float, all frames of all sequences (read as a memmap)
    root/templates.pkl         {subject: (N, 3) neutral}
    root/subj_seq_to_idx.pkl   {subject: {sentence: {frame: row of data_verts}}}
    root/<template>.ply|obj    any mesh of the topology, for the faces (e.g. FLAME_sample.ply),
                               or ``template=`` / ``root/templates/*.ply``

One :class:`Take` per subject/sentence, labelled with the sentence name; the subject's neutral is its
template. Pickles are read with a restricted unpickler that builds only dicts, lists, numbers,
strings and numpy arrays/scalars, so a tampered file cannot run code (it raises :class:`BadFileError`).
Frame numbers of a sentence must be consecutive (:class:`MissingFramesError` names the gap).
"""

from __future__ import annotations

import os
import pickle
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from facemotion_runtime.errors import MeshError
from facemotion_runtime.mesh_io import MESH_SUFFIXES, read_mesh
from tqdm.auto import tqdm

from .dataset import FaceData, Take
from .readers import (
    BadFileError,
    EmptyDatasetError,
    MissingFramesError,
    VertexCountError,
    folder_unit_scale,
    load_landmarks,
    natural_key,
)

_ALLOWED = {
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("collections", "OrderedDict"), ("builtins", "bytearray"),
    ("_codecs", "encode"),  # bytes inside protocol-2 pickles written by Python 3
}


class _SafeUnpickler(pickle.Unpickler):
    """Unpickler that refuses every global except numpy array/scalar reconstruction and OrderedDict."""

    def find_class(self, module: str, name: str):  # noqa: D401 - pickle API
        if (module, name) in _ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"global '{module}.{name}' is not allowed")


def load_pickle(path: Path) -> object:
    """Load one of VOCASET's pickles safely (Python 2 pickles are read with latin1 strings)."""
    if not path.is_file():
        raise EmptyDatasetError(f"{path} is missing; a VOCASET root holds data_verts.npy, templates.pkl "
                                "and subj_seq_to_idx.pkl")
    try:
        with open(path, "rb") as fh:
            return _SafeUnpickler(fh, encoding="latin1").load()
    except Exception as exc:  # UnpicklingError, EOFError, ValueError, ... on a bad file
        raise BadFileError(f"{path} is not a valid VOCASET pickle ({type(exc).__name__}: {exc}); "
                           "re-download it from the VOCASET release") from None


def _find_template(root: Path, template: str | os.PathLike | None) -> Path:
    if template is not None:
        return Path(template)
    for folder in (root, root / "templates"):
        if folder.is_dir():
            meshes = sorted((p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES),
                            key=lambda p: natural_key(p.name))
            if meshes:
                return meshes[0]
    raise EmptyDatasetError(f"no mesh for the faces in {root}: put FLAME_sample.ply (any mesh of the "
                            "topology) there or pass template=<path>")


def _as_str(x: object) -> str:
    return x.decode() if isinstance(x, bytes) else str(x)


def read_vocaset(root: str | os.PathLike, subjects: Sequence[str] | None = None,
                 sentences: Sequence[str] | None = None, landmarks: Sequence[int] | np.ndarray | None = None,
                 frame_step: int = 1, template: str | os.PathLike | None = None) -> FaceData:
    """Read a VOCASET-layout dataset: one take per subject/sentence, every ``frame_step``-th frame."""
    root = Path(root)
    if frame_step < 1:
        raise ValueError("frame_step must be >= 1")
    scale, _ = folder_unit_scale(root, "m")
    verts_path = root / "data_verts.npy"
    if not verts_path.is_file():
        raise EmptyDatasetError(f"{verts_path} is missing; a VOCASET root holds data_verts.npy, templates.pkl "
                                "and subj_seq_to_idx.pkl")
    try:
        data = np.load(verts_path, mmap_mode="r", allow_pickle=False)
    except ValueError as exc:
        raise BadFileError(f"{verts_path} is not a numeric .npy array ({exc})") from None
    if data.ndim != 3 or data.shape[-1] != 3 or len(data) == 0:
        raise BadFileError(f"{verts_path} must hold (frames, vertices, 3) coordinates, got {data.shape}")
    templates = load_pickle(root / "templates.pkl")
    index = load_pickle(root / "subj_seq_to_idx.pkl")
    for path, obj in ((root / "templates.pkl", templates), (root / "subj_seq_to_idx.pkl", index)):
        if not isinstance(obj, dict) or not obj:
            raise BadFileError(f"{path} must hold a non-empty dict keyed by subject, got {type(obj).__name__}")
    templates = {_as_str(k): v for k, v in templates.items()}
    index = {_as_str(k): v for k, v in index.items()}
    names = sorted(index, key=natural_key)
    if subjects is not None:
        missing = sorted(set(subjects) - set(names))
        if missing:
            raise EmptyDatasetError(f"{root / 'subj_seq_to_idx.pkl'} has no subject(s) {', '.join(missing)}")
        names = [s for s in names if s in subjects]
    n_vertices = data.shape[1]
    mesh_path = _find_template(root, template)
    try:
        mesh = read_mesh(mesh_path)
    except MeshError as exc:
        raise BadFileError(str(exc)) from None
    if len(mesh.vertices) != n_vertices:
        raise VertexCountError(f"{mesh_path} has {len(mesh.vertices)} vertices but {verts_path} frames have "
                               f"{n_vertices}; give a template of the dataset's topology")
    neutrals: dict[str, np.ndarray] = {}
    takes: list[Take] = []
    for subj in tqdm(names, desc="VOCASET subjects"):
        if subj not in templates:
            raise BadFileError(f"{root / 'templates.pkl'} has no template for subject {subj}")
        tmpl = np.asarray(templates[subj], dtype=np.float64)
        if tmpl.shape != (n_vertices, 3):
            raise VertexCountError(f"{root / 'templates.pkl'}: template of {subj} has shape {tmpl.shape}, "
                                   f"expected ({n_vertices}, 3) like {verts_path}")
        neutrals[subj] = (tmpl * scale).astype(np.float32)
        seqs = index[subj]
        if not isinstance(seqs, dict):
            raise BadFileError(f"{root / 'subj_seq_to_idx.pkl'}: entry of {subj} must be a dict sentence -> frames")
        for sent in sorted(seqs, key=lambda s: natural_key(_as_str(s))):
            name = _as_str(sent)
            if sentences is not None and name not in sentences:
                continue
            frames = seqs[sent]
            where = f"{root / 'subj_seq_to_idx.pkl'} ({subj}/{name})"
            if not isinstance(frames, dict) or not frames:
                raise BadFileError(f"{where} must be a non-empty dict frame -> row")
            nums = np.array(sorted(int(k) for k in frames), dtype=np.int64)
            gaps = np.flatnonzero(np.diff(nums) != 1)
            if len(gaps):
                raise MissingFramesError(f"{where} is missing frames {nums[gaps[0]] + 1}..{nums[gaps[0] + 1] - 1}; "
                                         "restore the index or drop the sentence")
            key_of = {int(k): k for k in frames}
            rows = np.array([int(frames[key_of[n]]) for n in nums[::frame_step]], dtype=np.int64)
            if rows.min() < 0 or rows.max() >= len(data):
                raise BadFileError(f"{where} points at rows outside the {len(data)} frames of {verts_path}")
            takes.append(Take(subj, name, (np.asarray(data[rows], dtype=np.float64) * scale).astype(np.float32)))
    if not takes:
        raise EmptyDatasetError(f"{root} holds no sequences" + (f" for sentences {', '.join(sentences)}"
                                                                 if sentences else ""))
    lm = load_landmarks(root, landmarks, n_vertices)
    return FaceData(mesh.faces, lm, neutrals, takes, "mm", f"vocaset:{root}")
