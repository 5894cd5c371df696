"""Small ONNX models written as protobuf bytes by hand (no onnx package at run time).

The runtime builds a few one- to five-node float32 models in memory (:mod:`.onnx_matmul`,
:mod:`.linear_fit_model`). These helpers write the wire format of ``ModelProto`` with the field numbers of
``onnx/onnx.proto`` (IR version 8, opset 17); the test suite checks the bytes with the onnx package.
"""

from __future__ import annotations

import numpy as np

_LEN, _VARINT = 2, 0
FLOAT, INT64 = 1, 7  # TensorProto.DataType
_INTS = 7  # AttributeProto.AttributeType.INTS
IR_VERSION, OPSET = 8, 17


def _key(field: int, wire: int) -> bytes:
    return _uvarint(field << 3 | wire)


def _uvarint(n: int) -> bytes:
    n &= (1 << 64) - 1  # negative int64: two's complement, as protobuf writes it
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _bytes(field: int, payload: bytes) -> bytes:
    return _key(field, _LEN) + _uvarint(len(payload)) + payload


def _str(field: int, text: str) -> bytes:
    return _bytes(field, text.encode())


def _int(field: int, value: int) -> bytes:
    return _key(field, _VARINT) + _uvarint(value)


def value_info(name: str, dims: list[int | str], elem_type: int = FLOAT) -> bytes:
    """ValueInfoProto: name, TypeProto.tensor_type {elem_type, shape {dim value | param}}."""
    shape = b"".join(_bytes(1, _int(1, d) if isinstance(d, int) else _str(2, d)) for d in dims)
    tensor = _int(1, elem_type) + _bytes(2, shape)
    return _str(1, name) + _bytes(2, _bytes(1, tensor))


def node(op: str, inputs: list[str], outputs: list[str], name: str, **ints: list[int]) -> bytes:
    """NodeProto of ``op``; keyword arguments are INTS attributes (e.g. ``perm=[0, 2, 1]``)."""
    out = b"".join(_str(1, i) for i in inputs) + b"".join(_str(2, o) for o in outputs)
    out += _str(3, name) + _str(4, op)
    for key, values in ints.items():
        out += _bytes(5, _str(1, key) + b"".join(_int(8, v) for v in values) + _int(20, _INTS))
    return out


def int64_tensor(name: str, values: list[int]) -> bytes:
    """TensorProto: a 1-D int64 initializer (dims, data_type, name, raw_data little-endian)."""
    raw = np.asarray(values, "<i8").tobytes()
    return _int(1, len(values)) + _int(2, INT64) + _str(8, name) + _bytes(9, raw)


def model_bytes(graph_name: str, nodes: list[bytes], inputs: list[bytes], outputs: list[bytes],
                initializers: list[bytes] = ()) -> bytes:
    """ModelProto bytes of one graph (nodes, initializers, inputs, outputs as from the helpers above)."""
    graph = (b"".join(_bytes(1, n) for n in nodes) + _str(2, graph_name)
             + b"".join(_bytes(5, t) for t in initializers)
             + b"".join(_bytes(11, i) for i in inputs) + b"".join(_bytes(12, o) for o in outputs))
    opset = _str(1, "") + _int(2, OPSET)
    return _int(1, IR_VERSION) + _str(2, "facemotion-runtime") + _bytes(7, graph) + _bytes(8, opset)
