"""Reading arrays from an untrusted ``.npz`` with every size checked before anything is allocated.

``np.load`` trusts the file: a ``.npy`` renamed ``.npz`` comes back as an array, a truncated archive
raises ``BadZipFile``, a zip bomb or a header claiming shape ``(1e12, 68, 3)`` allocates (or tries to)
whatever it says. :func:`load_arrays` instead

1. checks the zip signature (and names a renamed ``.npy``);
2. for each wanted member reads only its ``.npy`` header: no object dtype, a declared size of at most
   :data:`MAX_ARRAY_BYTES`, and no more data than the member's (uncompressed) size can hold -- the zip
   reader never returns more than that size, so decompression is bounded too;
3. then reads the array (``allow_pickle=False``).

Every failure raises the given :class:`~facemotion_runtime.errors.FaceMotionError` subclass, one line.
"""

from __future__ import annotations

import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .errors import FaceMotionError, InputError

MAX_ARRAY_BYTES = 2 << 30  # 2 GiB per array: ~3,000 frames of a 5k-vertex face in float64 fit 40 times
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"
_READ_ERRORS = (OSError, EOFError, ValueError, zipfile.BadZipFile, zlib.error, NotImplementedError,
                RuntimeError, OverflowError)


def _header(fh) -> tuple[tuple[int, ...], np.dtype]:
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version in ((2, 0), (3, 0)):
        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f"unsupported .npy version {version}")
    return shape, dtype


def load_arrays(path: str | os.PathLike, keys: tuple[str, ...] | None = None, *,
                error: type[FaceMotionError] = InputError,
                max_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The arrays ``keys`` (default: all) of the ``.npz`` at ``path`` that it holds, size-checked first.

    ``max_bytes`` bounds each array (default :data:`MAX_ARRAY_BYTES`).
    """
    path = Path(path)
    max_bytes = MAX_ARRAY_BYTES if max_bytes is None else max_bytes
    try:
        with open(path, "rb") as fh:
            magic = fh.read(6)
    except OSError as exc:
        raise error(f"{path} cannot be read ({exc.strerror})") from None
    if magic.startswith(_NPY_MAGIC):
        raise error(f"{path} is a single .npy array, not an .npz archive; save it with np.savez(path, "
                    "landmarks=...) or rename it to .npy")
    if magic[:4] not in _ZIP_MAGIC:
        raise error(f"{path} is not an .npz (zip) archive; save it with np.savez")
    out: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            members = {n[:-4]: n for n in zf.namelist() if n.endswith(".npy")}
            for key in (members if keys is None else [k for k in keys if k in members]):
                info = zf.getinfo(members[key])
                with zf.open(info) as fh:
                    shape, dtype = _header(fh)
                    header_bytes = fh.tell()
                if dtype.hasobject:
                    raise error(f"{path}: array '{key}' holds Python objects, which facemotion does not load; "
                                "save numbers")
                nbytes = math.prod(int(s) for s in shape) * dtype.itemsize
                if nbytes > max_bytes:
                    raise error(f"{path}: array '{key}' claims shape {shape} ({nbytes:.3g} bytes), more than "
                                f"the {max_bytes} bytes facemotion reads per array; split or subsample it")
                if nbytes > info.file_size - header_bytes:
                    raise error(f"{path}: array '{key}' claims shape {shape} ({nbytes} bytes) but holds "
                                f"{info.file_size - header_bytes}; the file is truncated or corrupt")
                with zf.open(info) as fh:
                    out[key] = np.lib.format.read_array(fh, allow_pickle=False)
    except FaceMotionError:
        raise
    except MemoryError:
        raise error(f"{path} is too large to read into memory") from None
    except _READ_ERRORS as exc:
        raise error(f"{path} could not be read as an .npz ({type(exc).__name__}: {exc}); "
                    "the file is truncated or corrupt, save it again with np.savez") from None
    return out
