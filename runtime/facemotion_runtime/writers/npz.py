"""The ``npz`` format: one ``.npz`` in the layout :meth:`Sequence.load` reads, streamed chunk by chunk.

Members: ``vertices`` (T, N, 3) float32, ``faces`` (F, 3) int32, ``landmark_indices`` (k,) int64,
``labels`` (T,) str, ``fps`` float64, ``units`` str, ``format_version`` int64 (:data:`FORMAT_VERSION`),
and ``uv`` (N, 2) float32 where the mesh has texture coordinates (a fitted face whose file had them).
``vertices.npy`` is written into the (deflated, zip64) archive as it comes, behind a header written up
front from ``info.frames``; the other members follow at commit. Memory: one chunk.
"""

from __future__ import annotations

import contextlib
import io
import zipfile

import numpy as np

from .._atomic import AtomicFile
from ..errors import OutputError
from .base import ChunkWriter, SequenceInfo

FORMAT_VERSION = 1
_SLICE = 64  # frames handed to the compressor at once (bounds its input buffer for a whole sequence)


def _npy_header(shape: tuple[int, ...], dtype: np.dtype) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(dtype),
                                               "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _save_member(zf: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
    with zf.open(name + ".npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array(fh, np.asarray(array), allow_pickle=False)


class NpzWriter(ChunkWriter):
    """Stream a sequence into one ``.npz`` (needs ``info.frames``, the total, for the array header)."""

    def __init__(self, path, info: SequenceInfo, *, overwrite: bool = False) -> None:
        super().__init__(path, info, overwrite=overwrite)
        if info.frames is None:
            raise OutputError(f"internal error: a .npz output ({path}) needs the frame count up front")
        self._file = AtomicFile(path)
        self._labels: list[str] = []
        try:
            self._zip = zipfile.ZipFile(self._file.tmp, "w", zipfile.ZIP_DEFLATED, allowZip64=True)
            self._vertices = self._zip.open("vertices.npy", "w", force_zip64=True)
            self._vertices.write(_npy_header((info.frames, info.num_vertices, 3), np.dtype(np.float32)))
        except BaseException:
            self._abort()
            raise

    def _add(self, chunk) -> None:
        v = chunk.vertices
        if v.shape[1:] != (self.info.num_vertices, 3):
            raise OutputError(f"internal error: chunk of shape {v.shape} for {self.info.num_vertices} vertices")
        for i in range(0, len(v), _SLICE):
            self._vertices.write(np.ascontiguousarray(v[i:i + _SLICE], dtype="<f4"))
        self._labels.extend(chunk.labels)

    def _commit(self) -> None:
        self._vertices.close()
        info = self.info
        members = [("faces", np.asarray(info.faces, dtype=np.int32)),
                   ("landmark_indices", np.asarray(info.landmark_indices, dtype=np.int64)),
                   ("labels", np.asarray(self._labels, dtype=str)), ("fps", np.float64(info.fps)),
                   ("units", np.asarray(info.units)), ("format_version", np.int64(FORMAT_VERSION))]
        if info.uv is not None:
            members.append(("uv", np.asarray(info.uv, dtype=np.float32)))
        for name, value in members:
            _save_member(self._zip, name, value)
        self._zip.close()
        self._file.commit()

    def _abort(self) -> None:
        for closer in ("_vertices", "_zip"):
            with contextlib.suppress(Exception):
                getattr(self, closer).close()
        self._file.abort()
