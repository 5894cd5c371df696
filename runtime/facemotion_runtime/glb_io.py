"""Low-level binary glTF (``.glb``) plumbing: numpy and the standard library only.

* :func:`read_glb_chunks` splits a ``.glb`` into its JSON document (a dict) and its BIN chunk (bytes).
* :class:`BinBuilder` appends 4-byte aligned blocks to a BIN chunk under construction and adds the
  ``bufferViews`` and ``accessors`` that point at them to a glTF dict (after any already there).
* :func:`write_glb_file` writes a JSON document plus BIN blocks as one ``.glb``, atomically.
* :func:`accessor_array` reads any accessor back as a float array (normalized integers dequantized).
* :class:`AtomicSpool` is a temporary file next to an output, removed on commit or abort.

The constants and :func:`~facemotion_runtime.gltf.vertex_normals` come from :mod:`facemotion_runtime.gltf`.
"""

from __future__ import annotations

import json
import os
import struct
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ._atomic import absolute, atomic_path, prepare_parent
from .errors import InputError, OutputError
from .gltf import (
    _ARRAY_BUFFER,
    _BIN_CHUNK,
    _ELEMENT_ARRAY_BUFFER,
    _FLOAT,
    _GLB_MAGIC,
    _JSON_CHUNK,
    _U16,
    _U32,
)

FLOAT, UNSIGNED_SHORT, UNSIGNED_INT, SHORT, BYTE, UNSIGNED_BYTE = _FLOAT, _U16, _U32, 5122, 5120, 5121
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = _ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER
COMPONENT_DTYPES = {FLOAT: "<f4", UNSIGNED_SHORT: "<u2", UNSIGNED_INT: "<u4", SHORT: "<i2", BYTE: "i1",
                    UNSIGNED_BYTE: "u1"}
TYPE_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_NORMALIZE_DIV = {SHORT: 32767.0, BYTE: 127.0, UNSIGNED_SHORT: 65535.0, UNSIGNED_BYTE: 255.0}


def pad4(n: int) -> int:
    """Bytes of padding that bring ``n`` to a multiple of 4."""
    return (-n) % 4


def read_glb_chunks(path: str | os.PathLike) -> tuple[dict, bytes]:
    """The JSON document and the BIN chunk (``b""`` if none) of a ``.glb`` file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}; give an existing .glb file") from None
    if len(data) < 20:
        raise InputError(f"{path} is not a glTF 2.0 binary (.glb) file; export the character as .glb")
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2 or total > len(data):
        raise InputError(f"{path} is not a glTF 2.0 binary (.glb) file (or it is truncated); export it as .glb")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    if jtype != _JSON_CHUNK or 20 + jlen > total:
        raise InputError(f"{path} has no JSON chunk first; it is not a valid .glb file")
    try:
        gltf = json.loads(data[20:20 + jlen].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path} holds unreadable glTF JSON ({exc}); re-export the file") from None
    binary = b""
    off = 20 + jlen
    if off + 8 <= total:
        blen, btype = struct.unpack_from("<II", data, off)
        if btype == _BIN_CHUNK:
            if off + 8 + blen > total:
                raise InputError(f"{path} is truncated (its BIN chunk runs past the end); re-export the file")
            binary = data[off + 8:off + 8 + blen]
    return gltf, binary


class BinBuilder:
    """Blocks of a BIN chunk under construction, registered as bufferViews/accessors of ``gltf``.

    ``start`` is the byte length of data already in the buffer (the blocks follow it, 4-byte aligned).
    """

    def __init__(self, gltf: dict, start: int = 0) -> None:
        self.gltf = gltf
        self.start = int(start)
        self.blocks: list[bytes] = []
        self.length = int(start)  # bytes of the buffer so far, existing data included

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        """Append ``data`` (aligned to 4 bytes) as a new bufferView; return its index."""
        pad = pad4(self.length)
        if pad:
            self.blocks.append(b"\0" * pad)
            self.length += pad
        entry = {"buffer": 0, "byteOffset": self.length, "byteLength": len(data)}
        if stride is not None:
            entry["byteStride"] = stride
        if target is not None:
            entry["target"] = target
        self.blocks.append(bytes(data))
        self.length += len(data)
        views = self.gltf.setdefault("bufferViews", [])
        views.append(entry)
        return len(views) - 1

    def accessor(self, array: np.ndarray, ctype: int, atype: str, *, target: int | None = None,
                 normalized: bool = False, bounds: bool = False, stride: int | None = None,
                 count: int | None = None) -> int:
        """Append ``array`` (already of the component dtype) as a bufferView + accessor; return its index.

        ``stride`` pads each element to that many bytes (vertex attributes must be 4-byte aligned);
        ``bounds`` adds the ``min``/``max`` the spec requires for positions and animation inputs.
        """
        a = np.ascontiguousarray(array, dtype=COMPONENT_DTYPES[ctype])
        width = TYPE_WIDTHS[atype]
        elems = a.reshape(-1, width)
        n = len(elems) if count is None else count
        if stride is not None and stride != elems.itemsize * width:
            padded = np.zeros((len(elems), stride // elems.itemsize), dtype=elems.dtype)
            padded[:, :width] = elems
            data = padded.tobytes()
        else:
            data, stride = elems.tobytes(), None
        entry = {"bufferView": self.view(data, target, stride), "componentType": ctype, "count": n,
                 "type": atype}
        if normalized:
            entry["normalized"] = True
        if bounds:
            lo, hi = elems.min(0), elems.max(0)
            cast = float if ctype == FLOAT else int
            entry["min"] = [cast(x) for x in lo]
            entry["max"] = [cast(x) for x in hi]
        accessors = self.gltf.setdefault("accessors", [])
        accessors.append(entry)
        return len(accessors) - 1


def write_glb_file(path: str | os.PathLike, gltf: dict, blocks: Iterable[bytes], bin_length: int) -> Path:
    """Write ``gltf`` and the BIN ``blocks`` (``bin_length`` bytes in all) as a ``.glb``, atomically."""
    gltf.setdefault("buffers", [{}])[0]["byteLength"] = int(bin_length)
    js = json.dumps(gltf, separators=(",", ":")).encode()
    js += b" " * pad4(len(js))
    chunk = bin_length + pad4(bin_length)
    total = 12 + 8 + len(js) + (8 + chunk if bin_length else 0)
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
        fh.write(struct.pack("<II", len(js), _JSON_CHUNK) + js)
        if bin_length:
            fh.write(struct.pack("<II", chunk, _BIN_CHUNK))
            written = 0
            for b in blocks:
                fh.write(b)
                written += len(b)
            if written != bin_length:
                raise OutputError(f"internal error: BIN chunk of {written} bytes, expected {bin_length}")
            fh.write(b"\0" * pad4(bin_length))
    return path


def accessor_array(gltf: dict, binary: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` as a ``(count, width)`` array (``(count,)`` for scalars); normalized -> float."""
    acc = gltf["accessors"][index]
    dt = np.dtype(COMPONENT_DTYPES[acc["componentType"]])
    width = TYPE_WIDTHS[acc["type"]]
    count = acc["count"]
    if "bufferView" not in acc:
        out = np.zeros((count, width), dtype=dt)
    else:
        bv = gltf["bufferViews"][acc["bufferView"]]
        off = bv.get("byteOffset", 0) + acc.get("byteOffset", 0)
        stride = bv.get("byteStride", dt.itemsize * width)
        raw = np.frombuffer(binary, dtype=np.uint8, count=stride * (count - 1) + dt.itemsize * width, offset=off)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, dt.itemsize * width), strides=(stride, 1))
        out = np.ascontiguousarray(rows).view(dt).reshape(count, width)
    if acc.get("normalized"):
        out = np.maximum(out.astype(np.float64) / _NORMALIZE_DIV[acc["componentType"]], -1.0)
    return out[:, 0] if acc["type"] == "SCALAR" else out


class AtomicSpool:
    """A temporary binary file next to ``path`` (same folder, hidden name), removed by :meth:`close`."""

    def __init__(self, path: str | os.PathLike, suffix: str = ".spool") -> None:
        target = absolute(path)
        prepare_parent(target)
        parent = target.parent
        fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix, dir=parent)
        self.path = Path(name)
        self.file = os.fdopen(fd, "w+b")
        self.size = 0

    def write(self, array: np.ndarray) -> None:
        data = memoryview(np.ascontiguousarray(array)).cast("B")  # no bytes copy of the block
        try:
            self.file.write(data)
        except OSError as exc:
            raise OutputError(f"cannot spool frames next to {self.path.parent}: {exc.strerror}; "
                              "free disk space or choose another output folder") from None
        self.size += len(data)

    def read_rows(self, row_shape: tuple[int, ...], dtype: str, rows: int):
        """Yield the spooled rows in blocks of at most ``rows``."""
        self.file.flush()
        item = int(np.prod(row_shape)) * np.dtype(dtype).itemsize
        total = self.size // item
        self.file.seek(0)
        for r0 in range(0, total, rows):
            n = min(rows, total - r0)
            buf = self.file.read(n * item)
            yield np.frombuffer(buf, dtype=dtype).reshape((n,) + row_shape)

    def close(self) -> None:
        try:
            self.file.close()
        finally:
            if self.path.exists():
                self.path.unlink()
