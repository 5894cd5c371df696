"""A small reader of the ONNX protobuf that finds tensors stored as *external data*, without the onnx package.

An ONNX tensor may keep its values in another file (``data_location = EXTERNAL`` and an
``external_data`` list naming a ``location`` relative to the model). Such a file is outside the sha256
check of ``manifest.json``, and onnxruntime resolves the location itself, so facemotion refuses every
model that uses external data (our exports never do). :func:`external_tensors` walks the protobuf wire
format of ``ModelProto`` -> ``GraphProto`` (initializers, sparse initializers, node attributes,
sub-graphs) and ``FunctionProto`` nodes, and returns the names of external tensors; a buffer that is
not valid protobuf raises :class:`ValueError`. Field numbers are those of ``onnx/onnx.proto`` (IR v3+).
"""

from __future__ import annotations

from collections.abc import Iterator

_VARINT, _I64, _LEN, _I32 = 0, 1, 2, 5
_MAX_DEPTH = 64  # nested sub-graphs (If/Loop bodies); deeper is refused as malformed

# message -> {field number: child message}; fields not listed are skipped by their wire length
_MODEL = {7: "graph", 20: "training", 25: "function"}
_TRAINING = {1: "graph", 2: "graph"}
_GRAPH = {1: "node", 5: "tensor", 15: "sparse"}
_FUNCTION = {7: "node"}
_NODE = {5: "attribute"}
_ATTRIBUTE = {5: "tensor", 6: "graph", 10: "tensor", 11: "graph", 22: "sparse", 23: "sparse"}
_SPARSE = {1: "tensor", 2: "tensor"}
_CHILDREN = {"model": _MODEL, "training": _TRAINING, "graph": _GRAPH, "function": _FUNCTION, "node": _NODE, "attribute": _ATTRIBUTE,
             "sparse": _SPARSE}
_TENSOR_NAME, _TENSOR_EXTERNAL_DATA, _TENSOR_DATA_LOCATION = 8, 13, 14


def _varint(buf: memoryview, pos: int, end: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= end or shift > 63:
            raise ValueError("truncated or overlong varint")
        byte = buf[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, pos
        shift += 7


def _fields(buf: memoryview, pos: int, end: int) -> Iterator[tuple[int, int, int | tuple[int, int]]]:
    """``(field, wire type, value)`` of one message; a length-delimited value is its ``(start, end)``."""
    while pos < end:
        key, pos = _varint(buf, pos, end)
        field, wire = key >> 3, key & 7
        if field == 0:
            raise ValueError("field number 0")
        if wire == _VARINT:
            value, pos = _varint(buf, pos, end)
            yield field, wire, value
        elif wire in (_I64, _I32):
            pos += 8 if wire == _I64 else 4
            if pos > end:
                raise ValueError("truncated fixed-width field")
            yield field, wire, 0
        elif wire == _LEN:
            length, pos = _varint(buf, pos, end)
            if pos + length > end:
                raise ValueError("length-delimited field runs past its message")
            yield field, wire, (pos, pos + length)
            pos += length
        else:
            raise ValueError(f"unsupported wire type {wire}")


def _tensor(buf: memoryview, start: int, end: int) -> str | None:
    """The tensor's name if it is stored externally, else ``None``."""
    name, external = "", False
    for field, wire, value in _fields(buf, start, end):
        if field == _TENSOR_NAME and wire == _LEN:
            name = bytes(buf[value[0]:value[1]]).decode("utf-8", "replace")
        elif field == _TENSOR_EXTERNAL_DATA and wire == _LEN:
            external = True
        elif field == _TENSOR_DATA_LOCATION and wire == _VARINT and value != 0:
            external = True
    return (name or "<unnamed>") if external else None


def external_tensors(data: bytes) -> list[str]:
    """Names of the tensors of an ONNX model (serialised ``ModelProto``) that use external data."""
    buf = memoryview(data)
    found: list[str] = []
    stack = [("model", 0, len(buf), 0)]
    while stack:
        kind, start, end, depth = stack.pop()
        if depth > _MAX_DEPTH:
            raise ValueError("graphs nested too deeply")
        if kind == "tensor":
            name = _tensor(buf, start, end)
            if name is not None:
                found.append(name)
            continue
        children = _CHILDREN[kind]
        for field, wire, value in _fields(buf, start, end):
            if wire == _LEN and field in children:
                stack.append((children[field], value[0], value[1], depth + 1))
    return found
