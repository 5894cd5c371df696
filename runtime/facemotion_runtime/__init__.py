"""facemotion-runtime: 4D facial expression generation with numpy + onnxruntime (no torch).

The maths of the method lives here, once, and training and export import it:
:mod:`~facemotion_runtime.srvf` (SRVF encode/decode, amplitude), :mod:`~facemotion_runtime.sphere`
(the unit Hilbert sphere), :mod:`~facemotion_runtime.normalise` (landmark normalisation),
:mod:`~facemotion_runtime.motion` (a motion applied to a face), :mod:`~facemotion_runtime.mesh_io`
and :mod:`~facemotion_runtime.sequence` (meshes and 4D sequences). :class:`FaceMotion`
(:mod:`~facemotion_runtime.api`) runs the ONNX models; ``facemotion`` (:mod:`~facemotion_runtime.cli`)
is its command line. :meth:`FaceMotion.fit` fits a mesh of any topology into a
:class:`~facemotion_runtime.fitted.FittedFace`, accepted wherever a mesh is.
"""

from .api import FaceMotion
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
from .fitted import FittedFace
from .mesh_io import Mesh, faces_hash, read_mesh, write_mesh
from .sequence import Sequence

__version__ = "0.1.0"

__all__ = [
    "FaceMotionError", "FitError", "FittedFace", "InputError", "LabelError", "MeshError", "ModelError", "OutputError", "TopologyError",
    "FaceMotion", "Mesh", "Sequence", "faces_hash", "read_mesh", "write_mesh", "__version__",
]
