"""Errors a user can cause, each with a message that names the problem and the fix.

Every error raised for bad input derives from :class:`FaceMotionError`, so an application (and the
``facemotion`` CLI) can catch one type and show its one-line message without a traceback.
"""

from __future__ import annotations


class FaceMotionError(Exception):
    """Base class of all user-facing facemotion errors; its message is always one line.

    Line breaks in the message (e.g. from an onnxruntime or numpy error quoted in it) are folded into
    spaces, so a CLI or a log shows one line per error.
    """

    def __str__(self) -> str:
        return " ".join(super().__str__().split())


class MeshError(FaceMotionError):
    """A mesh (a file or an array) is unreadable, empty, truncated, or holds NaN/inf coordinates."""


class TopologyError(FaceMotionError):
    """A mesh does not match the topology (vertex count, faces) a model was trained on."""


class LabelError(FaceMotionError):
    """An expression label is not one the model knows."""


class ModelError(FaceMotionError):
    """A model file is missing, truncated, tampered with, or of an unknown format version."""


class OutputError(FaceMotionError):
    """An output path cannot be written."""


class InputError(FaceMotionError):
    """An argument or a landmark-track source has the wrong type, shape or range, or holds NaN/inf."""


class FitError(FaceMotionError):
    """A mesh cannot be fitted: not a face, not a surface, or landmarks that do not fit it."""
