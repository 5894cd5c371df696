"""A face's 52 ARKit blendshapes: the mapping from a rig's shape names, compact storage, evaluation.

:class:`ArkitRig` holds ``deltas`` (52, N, 3) float32 mm in :data:`~.arkit_names.ARKIT_NAMES` order (a
shape the source rig lacks is all zeros and ``present`` is False for it) and the 68 landmark vertex
indices. ``evaluate(weights (T, 52)) -> (T, N, 3)`` is the linear blend ``weights @ deltas``.

**Names** (:func:`arkit_source`). ARKit's ``...Left``/``...Right`` are ICT-FaceKit's ``..._L``/``..._R``
(both sides are the subject's own). ICT splits two of Apple's shapes and lacks one:

* ``browInnerUp`` = ``browInnerUp_L + browInnerUp_R`` (the pair driven together by one weight);
* ``cheekPuff`` = ``cheekPuff_L + cheekPuff_R`` (likewise);
* ``tongueOut``: no shape (the mesh has no tongue); its delta is zero, so it is always solved as 0.

:func:`arkit_weights` maps a weight vector in the source rig's names onto the 52 the same way (a split
pair's ARKit weight is the mean of its two sides, the weight that best reproduces the pair when both
sides are driven together with equal weights).

**Storage** (:meth:`ArkitRig.save` / :meth:`ArkitRig.load`, ``.npz``): per shape only the vertices that
move more than :data:`SPARSE_MM` (a vertex-level threshold, so every dropped delta is below it), each
coordinate as int16 with a per-shape scale (max |coordinate| / 32767); compressed. Worst-case error per
vertex: ``SPARSE_MM`` + sqrt(3)/2 * scale, checked by the build against :data:`MAX_STORAGE_ERROR_MM`
(0.01 mm). float16 would not do: at 42 mm (ICT ``jawOpen``) its spacing is 0.031 mm.
"""

from __future__ import annotations

import io
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .arkit_names import ARKIT_NAMES
from .errors import ModelError

SPARSE_MM = 0.002
MAX_STORAGE_ERROR_MM = 0.01
PAIRED = ("browInnerUp", "cheekPuff")  # one ARKit shape, two sides in ICT-FaceKit
RIG_FORMAT = "arkit-rig-sparse-int16-v1"
_GRAM_COLUMNS = 4096  # columns of the shapes per float64 block of dense_gram (1.7 MB)


def arkit_source(name: str) -> tuple[str, ...]:
    """The source-rig (ICT-FaceKit style) shape names that make up ARKit shape ``name``."""
    if name in PAIRED:
        return (f"{name}_L", f"{name}_R")
    for side, suffix in (("Left", "_L"), ("Right", "_R")):
        if name.endswith(side):
            return (name[: -len(side)] + suffix,)
    return (name,)


def _lookup(source_names: list[str]) -> dict[str, int]:
    return {n: i for i, n in enumerate(source_names)}


def arkit_deltas(source_names: list[str], source_deltas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(deltas (52, N, 3), present (52,)) from a rig's named shapes (S, N, 3) (see module docstring).

    A name found in ARKit form too (``eyeBlinkLeft``) is accepted as is.
    """
    src = np.asarray(source_deltas, dtype=np.float64)
    index = _lookup(list(source_names))
    out = np.zeros((len(ARKIT_NAMES),) + src.shape[1:], np.float64)
    present = np.zeros(len(ARKIT_NAMES), bool)
    for j, name in enumerate(ARKIT_NAMES):
        parts = [name] if name in index else [p for p in arkit_source(name) if p in index]
        if parts:
            out[j] = src[[index[p] for p in parts]].sum(0)
            present[j] = True
    return out, present


def arkit_weights(source_names: list[str], weights: np.ndarray) -> np.ndarray:
    """Weights (..., 52) in ARKit order from weights (..., S) in ``source_names`` order (pairs: mean)."""
    w = np.asarray(weights, dtype=np.float64)
    index = _lookup(list(source_names))
    out = np.zeros(w.shape[:-1] + (len(ARKIT_NAMES),))
    for j, name in enumerate(ARKIT_NAMES):
        parts = [name] if name in index else [p for p in arkit_source(name) if p in index]
        if parts:
            out[..., j] = w[..., [index[p] for p in parts]].mean(-1)
    return out


@dataclass
class ArkitRig:
    """The 52 ARKit shape deltas of one face (mm) and its 68 landmark vertex indices."""

    deltas: np.ndarray  # (52, N, 3) float32
    present: np.ndarray  # (52,) bool
    landmarks: np.ndarray  # (68,) int64
    source: str = ""

    def __post_init__(self) -> None:
        self.deltas = np.asarray(self.deltas, dtype=np.float32)
        self.present = np.asarray(self.present, dtype=bool)
        self.landmarks = np.asarray(self.landmarks, dtype=np.int64)
        if self.deltas.ndim != 3 or self.deltas.shape[0] != len(ARKIT_NAMES) or self.deltas.shape[2] != 3:
            raise ModelError(f"an ARKit rig needs deltas (52, N, 3), got {self.deltas.shape}")
        self._flat = np.ascontiguousarray(self.deltas.reshape(len(ARKIT_NAMES), -1))
        self._gram: np.ndarray | None = None

    @classmethod
    def from_named(cls, names: list[str], deltas: np.ndarray, landmarks: np.ndarray, source: str = "") -> ArkitRig:
        """An ARKit rig from a rig's named shapes (ICT-FaceKit names or ARKit names)."""
        d, present = arkit_deltas(names, deltas)
        return cls(d, present, landmarks, source)

    @property
    def num_vertices(self) -> int:
        return int(self.deltas.shape[1])

    @property
    def flat(self) -> np.ndarray:
        """(52, N*3) float32 view of the deltas."""
        return self._flat

    def evaluate(self, weights: np.ndarray) -> np.ndarray:
        """Displacements (T, N, 3) float32 of weights (T, 52)."""
        w = np.atleast_2d(np.asarray(weights, dtype=np.float32))
        return (w @ self._flat).reshape(len(w), self.num_vertices, 3)

    def landmark_design(self) -> np.ndarray:
        """(68*3, 52) float64: each shape's landmark displacement, flattened like ``(68, 3)``."""
        return self.deltas[:, self.landmarks].reshape(len(ARKIT_NAMES), -1).T.astype(np.float64)

    def dense_gram(self) -> np.ndarray:
        """(52, 52) float64 ``D D^T`` of the flattened shapes (the dense design's normal matrix), summed over
        blocks of columns: no float64 copy of the shapes (cached)."""
        if self._gram is None:
            g = np.zeros((len(ARKIT_NAMES),) * 2)
            for j in range(0, self._flat.shape[1], _GRAM_COLUMNS):
                block = self._flat[:, j:j + _GRAM_COLUMNS].astype(np.float64)
                g += block @ block.T
            self._gram = g
        return self._gram

    def dense_design(self) -> np.ndarray:
        """(N*3, 52) float64 design matrix of the dense shapes."""
        return self._flat.T.astype(np.float64)

    # ------------------------------------------------------------------------------------ storage
    def encode(self, sparse_mm: float = SPARSE_MM) -> dict[str, np.ndarray]:
        """The compact arrays of :meth:`save`."""
        norms = np.linalg.norm(self.deltas, axis=-1)  # (52, N)
        keep = norms > sparse_mm
        counts = keep.sum(1)
        shape_idx, vert_idx = np.nonzero(keep)
        values = self.deltas[shape_idx, vert_idx]  # (K, 3)
        scales = np.abs(self.deltas).max(axis=(1, 2)) / 32767.0
        scales = np.where(scales > 0, scales, 1.0).astype(np.float64)
        q = np.rint(values / scales[shape_idx, None]).astype(np.int16)
        idx_type = np.uint16 if self.num_vertices <= 2**16 else np.uint32
        return {"format": np.asarray(RIG_FORMAT), "num_vertices": np.int64(self.num_vertices),
                "counts": counts.astype(np.int64), "indices": vert_idx.astype(idx_type), "values": q,
                "scales": scales, "present": self.present, "landmarks": self.landmarks,
                "names": np.asarray(ARKIT_NAMES), "sparse_mm": np.float64(sparse_mm), "source": np.asarray(self.source)}

    @classmethod
    def decode(cls, z, name: str = "rig") -> ArkitRig:
        """Rebuild a rig from the arrays of :meth:`encode` (an ``np.load`` result or a dict)."""
        try:
            if str(z["format"]) != RIG_FORMAT:
                raise ModelError(f"{name} is in format {z['format']}, this runtime reads {RIG_FORMAT}; "
                                 "rebuild the models")
            if tuple(str(s) for s in z["names"]) != ARKIT_NAMES:
                raise ModelError(f"{name} does not hold the 52 ARKit shapes in Apple's order; rebuild the models")
            n, counts = int(z["num_vertices"]), np.asarray(z["counts"], np.int64)
            indices, values, scales = np.asarray(z["indices"], np.int64), z["values"], z["scales"]
            shape_idx = np.repeat(np.arange(len(ARKIT_NAMES)), counts)
            if len(shape_idx) != len(indices) or len(values) != len(indices) or indices.max(initial=0) >= n:
                raise ModelError(f"{name}: its sparse arrays do not fit together; rebuild the models")
            deltas = np.zeros((len(ARKIT_NAMES), n, 3), np.float32)
            deltas[shape_idx, indices] = values.astype(np.float64) * np.asarray(scales)[shape_idx, None]
            return cls(deltas, z["present"], z["landmarks"], str(z["source"]))
        except KeyError as exc:
            raise ModelError(f"{name} lacks the array {exc}; rebuild the models") from None

    def save(self, path: str | os.PathLike, sparse_mm: float = SPARSE_MM) -> Path:
        """Write the compact ``.npz`` (atomic)."""
        path = Path(path)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **self.encode(sparse_mm))
        return path

    @classmethod
    def load(cls, path: str | os.PathLike, data: bytes | None = None) -> ArkitRig:
        """Read a rig file; ``data``: its bytes, already read (and checked against the manifest)."""
        path = Path(path)
        try:
            with np.load(path if data is None else io.BytesIO(data), allow_pickle=False) as z:
                return cls.decode(z, path.name)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
            raise ModelError(f"{path} is not a facemotion ARKit rig ({exc}); rebuild the models") from None

    def storage_error_mm(self, sparse_mm: float = SPARSE_MM) -> float:
        """Max per-vertex error (mm) of the stored form against these deltas."""
        back = self.decode(self.encode(sparse_mm))
        return float(np.linalg.norm(back.deltas - self.deltas, axis=-1).max(initial=0.0))
