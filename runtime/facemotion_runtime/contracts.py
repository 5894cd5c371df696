"""The generator's and decoder's contracts: their metadata (typed and checked) and their ONNX inputs/outputs.

Metadata keys (``export.metadata`` writes them as ``metadata_props``, string -> JSON string; this module
reads them, from the manifest, and every value is type-checked, so a malformed manifest gives a
:class:`~facemotion_runtime.errors.ModelError` naming the key):

* all: ``format_version`` (int), ``kind`` ('generator' | 'decoder'), ``units`` ('mm'),
  ``training_data``, ``training_command`` (str).
* generator: ``labels`` (list of distinct str, index = label id), ``frames`` (30; the SRVF has
  frames-1 samples), ``num_landmarks`` (68), ``latent_dim`` (128), ``normalisation``
  (:data:`NORMALISATION`), ``amplitude`` (:data:`AMPLITUDE`), ``prototypes`` (labels x 68 x 3 finite
  numbers: each label's apex landmark displacement from neutral in the normalised frame of the neutral
  landmarks).
* decoder: ``num_vertices`` (int), ``topology_hash`` (str, :func:`~facemotion_runtime.mesh_io.faces_hash`),
  ``landmarks`` (68 distinct vertex indices, ints), ``normalisation`` (:data:`DECODER_IO`).

The ONNX interfaces (:func:`generator_io`, :func:`decoder_io`; ``None`` = the batch axis):

* generator: ``z`` float32 (B, latent_dim), ``start``/``end`` int64 (B,) -> ``srvf`` float32
  (B, frames-1, num_landmarks, 3), ``amplitude`` float32 (B,);
* decoder: ``landmark_displacement`` float32 (B, num_landmarks, 3) -> ``displacement`` float32
  (B, num_vertices, 3).
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from .errors import LabelError, ModelError

FORMAT_VERSION = 1
NORMALISATION = "reference-landmarks-centred-unit-frobenius"
AMPLITUDE = "curve-length-of-normalised-track"
DECODER_IO = "landmark-displacement-mm-to-vertex-displacement-mm"
MAX_SIZE = 1 << 24  # no dimension of a contract (labels, frames, vertices, ...) is larger

#: (name, onnx type, shape with None for the batch axis)
TensorSpec = tuple[str, str, tuple]


@dataclass(frozen=True)
class GeneratorContract:
    """What the generator expects and returns (from its metadata)."""

    labels: list[str]
    frames: int
    num_landmarks: int
    latent_dim: int
    prototypes: np.ndarray  # (L, 68, 3) normalised apex displacement per label
    training_data: str
    training_command: str

    def label_index(self, label: str) -> int:
        try:
            return self.labels.index(label)
        except ValueError:
            raise LabelError(f"unknown label '{label}'; valid labels: {', '.join(self.labels)}") from None


@dataclass(frozen=True)
class DecoderContract:
    """What the decoder expects and returns (from its metadata)."""

    num_vertices: int
    topology_hash: str
    landmarks: np.ndarray  # (68,) int64 vertex indices
    training_data: str
    training_command: str


def _get(meta: dict[str, str], key: str, name: str):
    if key not in meta:
        raise ModelError(f"{name} has no '{key}' in its metadata; it was not exported by facemotion's export")
    value = meta[key]
    if not isinstance(value, str):
        raise ModelError(f"{name}: metadata '{key}' is not a string (a JSON-encoded value); re-export the model")
    try:
        return json.loads(value)
    except (json.JSONDecodeError, RecursionError):
        raise ModelError(f"{name}: metadata '{key}' is not valid JSON; re-export the model") from None


def _int(meta: dict[str, str], key: str, name: str, low: int = 1) -> int:
    value = _get(meta, key, name)
    if not isinstance(value, int) or isinstance(value, bool) or not low <= value <= MAX_SIZE:
        raise ModelError(f"{name}: metadata '{key}' is {value!r}, expected an integer in [{low}, {MAX_SIZE}]; "
                         "re-export the model")
    return value


def _str(meta: dict[str, str], key: str, name: str) -> str:
    value = _get(meta, key, name)
    if not isinstance(value, str):
        raise ModelError(f"{name}: metadata '{key}' is {type(value).__name__}, expected a string; re-export the model")
    return value


def _expect(meta: dict[str, str], key: str, name: str, want, what: str) -> None:
    found = _get(meta, key, name)
    if found != want or type(found) is not type(want):
        raise ModelError(f"{name} {what} {found!r}, this facemotion-runtime needs {want!r}; "
                         "upgrade facemotion-runtime or re-export the model")


def _check_common(meta: dict[str, str], name: str, kind: str) -> None:
    _expect(meta, "format_version", name, FORMAT_VERSION, "has model format version")
    _expect(meta, "kind", name, kind, "is a model of kind")
    _expect(meta, "units", name, "mm", "works in units")


def _numbers(value, name: str, key: str, dtype) -> np.ndarray:
    """A JSON (nested) list of numbers as an array; anything else (strings, bools, ragged) is refused."""
    kinds = "iu" if dtype == np.int64 else "iuf"
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError, RecursionError):
        arr = None
    if arr is None or arr.dtype.kind not in kinds or (arr.dtype.kind == "f" and not np.all(np.isfinite(arr))):
        raise ModelError(f"{name}: metadata '{key}' is not a regular array of "
                         f"{'integers' if kinds == 'iu' else 'finite numbers'}; re-export the model")
    return arr.astype(dtype)


def parse_generator(meta: dict[str, str], name: str = "generator.onnx") -> GeneratorContract:
    """Read and check a generator's metadata contract."""
    _check_common(meta, name, "generator")
    _expect(meta, "normalisation", name, NORMALISATION, "uses normalisation")
    _expect(meta, "amplitude", name, AMPLITUDE, "uses amplitude")
    labels = _get(meta, "labels", name)
    if (not isinstance(labels, list) or not labels or not all(isinstance(s, str) and s for s in labels)
            or len(set(labels)) != len(labels)):
        raise ModelError(f"{name}: metadata 'labels' is not a list of distinct non-empty strings; re-export the model")
    k = _int(meta, "num_landmarks", name)
    frames = _int(meta, "frames", name, low=2)
    protos = _numbers(_get(meta, "prototypes", name), name, "prototypes", np.float64)
    if protos.shape != (len(labels), k, 3):
        raise ModelError(f"{name}: prototypes have shape {protos.shape}, expected ({len(labels)}, {k}, 3)")
    return GeneratorContract(labels, frames, k, _int(meta, "latent_dim", name), protos,
                             _str(meta, "training_data", name), _str(meta, "training_command", name))


def parse_decoder(meta: dict[str, str], name: str = "decoder.onnx") -> DecoderContract:
    """Read and check a decoder's metadata contract."""
    _check_common(meta, name, "decoder")
    _expect(meta, "normalisation", name, DECODER_IO, "maps")
    n = _int(meta, "num_vertices", name)
    landmarks = _numbers(_get(meta, "landmarks", name), name, "landmarks", np.int64)
    if (landmarks.ndim != 1 or len(landmarks) == 0 or landmarks.min() < 0 or landmarks.max() >= n
            or len(np.unique(landmarks)) != len(landmarks)):
        raise ModelError(f"{name}: landmark indices are not distinct vertex indices of its {n} vertices; "
                         "re-export the model")
    return DecoderContract(n, _str(meta, "topology_hash", name), landmarks,
                           _str(meta, "training_data", name), _str(meta, "training_command", name))


def generator_io(c: GeneratorContract) -> tuple[list[TensorSpec], list[TensorSpec]]:
    """The generator's ONNX inputs and outputs."""
    return ([("z", "tensor(float)", (None, c.latent_dim)), ("start", "tensor(int64)", (None,)),
             ("end", "tensor(int64)", (None,))],
            [("srvf", "tensor(float)", (None, c.frames - 1, c.num_landmarks, 3)),
             ("amplitude", "tensor(float)", (None,))])


def decoder_io(c: DecoderContract) -> tuple[list[TensorSpec], list[TensorSpec]]:
    """The decoder's ONNX inputs and outputs."""
    k = len(c.landmarks)
    return ([("landmark_displacement", "tensor(float)", (None, k, 3))],
            [("displacement", "tensor(float)", (None, c.num_vertices, 3))])
