"""The chunk-writer protocol every output format implements, and what a writer knows up front.

A writer is opened on a path with a :class:`SequenceInfo` (the constants of the sequence to come),
receives consecutive chunks (:class:`~facemotion_runtime.sequence.Sequence` of a few frames each) through
:meth:`ChunkWriter.add`, and on :meth:`ChunkWriter.commit` puts the finished output in place atomically;
:meth:`ChunkWriter.abort` (or leaving a ``with`` block by an exception) leaves nothing behind, parent
folders it created included. Any ``OSError`` becomes a one-line :class:`~facemotion_runtime.errors.OutputError`.

A subclass implements ``_add(chunk)``, ``_commit()`` and ``_abort()`` and may override the classmethod
:meth:`ChunkWriter.check_target` (called before any work, it must not create anything). A chunk is a
``Sequence``: writers take what they need (``vertices`` (t, N, 3) float32 in ``info.units``, ``labels``;
later ``blendshapes`` (t, 52)) and ignore the rest.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .._atomic import abort_on_error, os_error
from ..errors import OutputError


@dataclass(frozen=True)
class SequenceInfo:
    """What every chunk of one sequence shares, known before the first chunk.

    ``frames`` is the total frame count to come (None: unknown; ``.npz`` needs it, sizes are bounded
    from it); ``base`` (N, 3) is the rest mesh in ``units`` (e.g. the neutral face; default: the first
    frame). New fields will come with defaults, so writers and callers keep working.
    """

    faces: np.ndarray
    landmark_indices: np.ndarray
    num_vertices: int
    fps: float
    units: str = "mm"
    frames: int | None = None
    base: np.ndarray | None = None
    #: the face's ARKit shapes (52, N, 3) in ``units``, in :data:`~facemotion_runtime.arkit_names.ARKIT_NAMES`
    #: order, where the models have them (the ``arkit-glb`` format needs them)
    arkit_shapes: np.ndarray | None = None
    #: texture coordinates (N, 2) of the mesh (e.g. a fitted face's own UVs); written by every format
    #: that holds them (obj, ply, the .glb layouts, npz)
    uv: np.ndarray | None = None

    @classmethod
    def of(cls, sequence, *, base: np.ndarray | None = None) -> SequenceInfo:
        """The info of a whole :class:`~facemotion_runtime.sequence.Sequence` (or of its first chunk,
        with ``frames`` replaced by the caller)."""
        return cls(sequence.faces, sequence.landmark_indices, sequence.num_vertices, sequence.fps,
                   sequence.units, sequence.num_frames, base, uv=getattr(sequence, "uv", None))


class ChunkWriter:
    """Base class of the writers in the registry (:mod:`facemotion_runtime.writers`).

    ``ChunkWriter(path, info, *, overwrite=False)`` opens the output (temporary files only);
    ``add(chunk)`` appends frames; ``commit() -> Path`` finishes it; ``abort()`` discards it. As a
    context manager it commits on a normal exit and aborts on an exception.
    """

    #: True for formats written as a folder of files (the path names the folder)
    folder: ClassVar[bool] = False

    def __init__(self, path: str | os.PathLike, info: SequenceInfo, *, overwrite: bool = False) -> None:
        self.path = Path(path)
        self.info = info
        self.overwrite = bool(overwrite)
        self.frames_written = 0
        self._done = False

    @classmethod
    def check_target(cls, path: Path, overwrite: bool) -> None:
        """Refuse (:class:`OutputError`) a target this format must not replace; creates nothing.

        Default, for one-file formats: an existing folder is refused (a file replaces only a file).
        """
        if path.is_dir():
            raise OutputError(f"{path} is a folder, and this output is one file; name a file path, "
                              f"e.g. {path / ('out' + path.suffix)}")

    # -- the protocol -------------------------------------------------------------------------------
    def add(self, chunk) -> None:
        """Append the frames of ``chunk`` (a :class:`~facemotion_runtime.sequence.Sequence`)."""
        if self._done:
            raise OutputError(f"the writer of {self.path} is closed; open a new one")
        n = int(chunk.num_frames)
        if self.info.frames is not None and self.frames_written + n > self.info.frames:
            raise OutputError(f"internal error: more than the {self.info.frames} announced frames "
                              f"were given for {self.path}")
        try:
            self._add(chunk)
        except OSError as exc:
            self.abort()
            raise os_error(self.path, exc) from None
        self.frames_written += n

    def commit(self) -> Path:
        """Finish the output and put it in place atomically; returns its path."""
        if self._done:
            raise OutputError(f"the writer of {self.path} is already closed")
        if self.info.frames is not None and self.frames_written != self.info.frames:
            self.abort()
            raise OutputError(f"internal error: {self.frames_written} frames written to {self.path}, "
                              f"{self.info.frames} announced")
        with abort_on_error(self.path, self.abort):
            self._commit()
        self._done = True
        return self.path

    def abort(self) -> None:
        """Discard the output: nothing written stays behind."""
        if not self._done:
            self._done = True
            self._abort()

    def __enter__(self) -> ChunkWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._done:
            self.commit()

    # -- for subclasses -----------------------------------------------------------------------------
    def _add(self, chunk) -> None:
        raise NotImplementedError

    def _commit(self) -> None:
        raise NotImplementedError

    def _abort(self) -> None:
        raise NotImplementedError
