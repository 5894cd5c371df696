"""Chunk-by-chunk writers for long sequences: memory stays bounded by one chunk.

:func:`write_stream` takes an iterator of consecutive :class:`~facemotion_runtime.sequence.Sequence`
chunks and writes either a folder of per-frame meshes (``frame_00000.obj`` ...) or one ``.npz`` in the
layout of :meth:`Sequence.save` (``vertices`` is streamed into the zip as a ``.npy`` whose header is
written up front). Writes are atomic: a failure leaves neither a partial file nor a partial folder.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ._atomic import atomic_dir, atomic_path
from .errors import OutputError
from .mesh_io import write_mesh
from .sequence import FORMAT_VERSION, Sequence


def progress_bar(total: int, enabled: bool, desc: str):
    """A tqdm bar on stderr if tqdm is installed and ``enabled``, else a no-op with ``update``/``close``."""
    if enabled:
        try:
            from tqdm import tqdm

            return tqdm(total=total, desc=desc, unit="frame", leave=False)
        except ImportError:
            pass

    class _Null:
        def update(self, n: int = 1) -> None: ...

        def close(self) -> None: ...

    return _Null()


def _npy_header(shape: tuple[int, ...], dtype: np.dtype) -> bytes:
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": np.lib.format.dtype_to_descr(dtype),
                                               "fortran_order": False, "shape": shape})
    return buf.getvalue()


def _save_member(zf: zipfile.ZipFile, name: str, array: np.ndarray) -> None:
    with zf.open(name + ".npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array(fh, np.asarray(array), allow_pickle=False)


def write_npz_stream(chunks: Iterator[Sequence], path: Path, total: int, bar) -> Path:
    """Stream ``total`` frames of chunks into one ``.npz`` readable by :meth:`Sequence.load`."""
    first = next(chunks)
    labels = list(first.labels)
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        written = 0
        with zf.open("vertices.npy", "w", force_zip64=True) as fh:
            fh.write(_npy_header((total, first.num_vertices, 3), np.dtype(np.float32)))
            for i, chunk in enumerate(_chain(first, chunks)):
                fh.write(np.ascontiguousarray(chunk.vertices, dtype=np.float32).tobytes())
                labels += chunk.labels if i else []
                written += chunk.num_frames
                bar.update(chunk.num_frames)
        if written != total:
            raise OutputError(f"internal error: {written} frames written to {path}, {total} announced")
        for name, value in (("faces", first.faces), ("landmark_indices", first.landmark_indices),
                            ("labels", np.asarray(labels, dtype=str)), ("fps", np.float64(first.fps)),
                            ("units", np.asarray(first.units)), ("format_version", np.int64(FORMAT_VERSION))):
            _save_member(zf, name, value)
    return path


def _chain(first: Sequence, rest: Iterator[Sequence]) -> Iterator[Sequence]:
    yield first
    yield from rest


def write_frames_stream(chunks: Iterator[Sequence], path: Path, fmt: str, bar) -> Path:
    """Stream chunks into a folder of per-frame ``fmt`` meshes."""
    with atomic_dir(path) as tmp:
        t = 0
        for chunk in chunks:
            for v in chunk.vertices:
                write_mesh(tmp / f"frame_{t:05d}.{fmt}", v, chunk.faces)
                t += 1
            bar.update(chunk.num_frames)
    return path


def write_stream(chunks: Iterable[Sequence], path: str | os.PathLike, fmt: str, *, total: int,
                 progress: bool = False) -> Path:
    """Write consecutive chunks (``total`` frames in all) to ``path`` as ``fmt`` ('npz', 'obj' or 'ply')."""
    path = Path(path)
    bar = progress_bar(total, progress, f"writing {path.name}")
    try:
        if fmt == "npz":
            return write_npz_stream(iter(chunks), path, total, bar)
        if fmt in ("obj", "ply"):
            return write_frames_stream(iter(chunks), path, fmt, bar)
    finally:
        bar.close()
    raise OutputError(f"unknown output format '{fmt}'; use .npz, .glb, or a folder with format obj/ply")
