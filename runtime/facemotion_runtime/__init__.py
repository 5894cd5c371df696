"""facemotion-runtime: 4D facial expression generation with numpy + onnxruntime (no torch).

The maths of the method lives here, once, and training and export import it:
:mod:`~facemotion_runtime.srvf` (SRVF encode/decode, amplitude), :mod:`~facemotion_runtime.sphere`
(the unit Hilbert sphere), :mod:`~facemotion_runtime.normalise` (landmark normalisation),
:mod:`~facemotion_runtime.motion` (a motion applied to a face), :mod:`~facemotion_runtime.compose`
(generated transitions composed into landmark tracks, over any generator callable), :mod:`~facemotion_runtime.mesh_io`
and :mod:`~facemotion_runtime.sequence` (meshes and 4D sequences). :class:`FaceMotion`
(:mod:`~facemotion_runtime.api`) runs the ONNX models; ``facemotion`` (:mod:`~facemotion_runtime.cli`)
is its command line. :meth:`FaceMotion.fit` fits a mesh of any topology into a
:class:`~facemotion_runtime.fitted.FittedFace`, accepted wherever a mesh is.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from .errors import (
    FaceMotionError,
    FitError,
    InputError,
    LabelError,
    MeshError,
    ModelError,
    OutputError,
    TopologyError,
)

__version__ = "0.1.0"

# Imported on first use (PEP 562), so that ``facemotion --help`` and the error types load without
# numpy, onnxruntime or trimesh.
_LAZY = {"FaceMotion": "api", "Mesh": "mesh_io", "faces_hash": "mesh_io", "read_mesh": "mesh_io",
         "write_mesh": "mesh_io", "Sequence": "sequence", "FittedFace": "fitted"}

if TYPE_CHECKING:
    from .api import FaceMotion
    from .fitted import FittedFace
    from .mesh_io import Mesh, faces_hash, read_mesh, write_mesh
    from .sequence import Sequence

__all__ = [
    "FaceMotionError", "FitError", "FittedFace", "InputError", "LabelError", "MeshError", "ModelError", "OutputError", "TopologyError",
    "FaceMotion", "Mesh", "Sequence", "faces_hash", "read_mesh", "write_mesh", "__version__",
]


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
