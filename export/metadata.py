"""The contract every exported model carries in its ONNX ``metadata_props``.

Keys and conventions are defined once, in :mod:`facemotion_runtime.models` (the reader); this module
builds the string -> string map (each value JSON-encoded) and attaches it to an ``onnx.ModelProto``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import numpy as np
import onnx
from facemotion_runtime.models import AMPLITUDE, DECODER_IO, FORMAT_VERSION, NORMALISATION


def _enc(value) -> str:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    return json.dumps(value, separators=(",", ":"))


def _common(kind: str, training_data: str, training_command: str) -> dict[str, str]:
    return {"format_version": _enc(FORMAT_VERSION), "kind": _enc(kind), "units": _enc("mm"),
            "training_data": _enc(training_data), "training_command": _enc(training_command)}


def generator_metadata(labels: Sequence[str], prototypes: np.ndarray, *, frames: int = 30,
                       num_landmarks: int = 68, latent_dim: int = 128, training_data: str = "",
                       training_command: str = "") -> dict[str, str]:
    """Metadata of a generator; ``prototypes`` (L, 68, 3): normalised apex displacement per label."""
    protos = np.asarray(prototypes, dtype=np.float64)
    if protos.shape != (len(labels), num_landmarks, 3):
        raise ValueError(f"prototypes must be ({len(labels)}, {num_landmarks}, 3), got {protos.shape}")
    meta = _common("generator", training_data, training_command)
    meta.update({"labels": _enc(list(labels)), "frames": _enc(int(frames)),
                 "num_landmarks": _enc(int(num_landmarks)), "latent_dim": _enc(int(latent_dim)),
                 "normalisation": _enc(NORMALISATION), "amplitude": _enc(AMPLITUDE),
                 "prototypes": _enc(protos)})
    return meta


def decoder_metadata(num_vertices: int, topology_hash: str, landmarks: np.ndarray, *,
                     training_data: str = "", training_command: str = "") -> dict[str, str]:
    """Metadata of an S2D decoder (landmark displacement mm -> vertex displacement mm)."""
    meta = _common("decoder", training_data, training_command)
    meta.update({"num_vertices": _enc(int(num_vertices)), "topology_hash": _enc(str(topology_hash)),
                 "landmarks": _enc(np.asarray(landmarks, dtype=np.int64)), "normalisation": _enc(DECODER_IO)})
    return meta


def attach(model: onnx.ModelProto, metadata: dict[str, str]) -> onnx.ModelProto:
    """Replace the model's ``metadata_props`` with ``metadata``."""
    del model.metadata_props[:]
    onnx.helper.set_model_props(model, metadata)
    return model


def read(model: onnx.ModelProto) -> dict[str, str]:
    """The model's ``metadata_props`` as a dict."""
    return {p.key: p.value for p in model.metadata_props}
