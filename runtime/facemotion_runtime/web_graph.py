"""The page's dense decoding as a tiny ONNX graph, written without the ``onnx`` package.

``vertices = coefficients @ shapes + neutral``: inputs ``coefficients`` (T, 52), ``shapes`` (52, 3N) and
``neutral`` (1, 3N) float32, output ``vertices`` (T, 3N) float32 -- the ``linear``/``rig`` decoders'
``rig.evaluate`` plus :func:`~.motion.displace` as one MatMul and one Add, which onnxruntime-web runs
with its SIMD (and, cross-origin isolated, multi-threaded) GEMM. The shapes are a graph input, not an
initializer, so the file is a few hundred bytes and the page feeds the shapes it already holds
(``web.bin``). :func:`decode_graph_bytes` encodes the ModelProto directly (protobuf wire format, the
handful of fields used here; opset 13, IR version 7).
"""

from __future__ import annotations

ONNX_FLOAT = 1
OPSET = 13
IR_VERSION = 7


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number: int, value: bytes | str | int) -> bytes:
    if isinstance(value, int):
        return _varint(number << 3) + _varint(value)
    data = value.encode() if isinstance(value, str) else value
    return _varint(number << 3 | 2) + _varint(len(data)) + data


def _value_info(name: str, dims: list[int | str]) -> bytes:
    shape = b"".join(_field(1, _field(1, d) if isinstance(d, int) else _field(2, d)) for d in dims)
    tensor = _field(1, ONNX_FLOAT) + _field(2, shape)
    return _field(1, name) + _field(2, _field(1, tensor))


def _node(op: str, inputs: list[str], outputs: list[str], name: str, attributes: bytes = b"") -> bytes:
    return b"".join(_field(1, i) for i in inputs) + b"".join(_field(2, o) for o in outputs) + \
        _field(3, name) + _field(4, op) + attributes


def _attribute_ints(name: str, values: list[int]) -> bytes:
    """A NodeProto attribute (field 5) of type INTS (7); ``ints`` is field 8."""
    return _field(5, _field(1, name) + b"".join(_varint(8 << 3) + _varint(v) for v in values) + _field(20, 7))


def _attribute_int(name: str, value: int) -> bytes:
    """A NodeProto attribute of type INT (2); ``i`` is field 3."""
    return _field(5, _field(1, name) + _field(3, value) + _field(20, 2))


def decode_graph_bytes(num_shapes: int, num_coordinates: int, num_landmarks: int | None = None) -> bytes:
    """The ModelProto bytes of ``vertices = coefficients @ shapes + neutral`` (see the module notes).

    With ``num_landmarks`` (a decoder with a landmark fit, :mod:`.landmark_fit`): ``vertices = coefficients @
    shapes + flatten(transpose(landmarks @ spread)) + neutral``, inputs ``landmarks`` (T, 3, K) -- the landmark
    displacement, one row per coordinate -- and ``spread`` (K, N), the fit's weights transposed; ``shapes``
    are then the fit's corrected shapes (``c D' + W x``, as :class:`~.decoders.LinearDecoder` decodes)."""
    fit = num_landmarks is not None
    nodes = [_field(1, _node("MatMul", ["coefficients", "shapes"], ["dense"], "decode"))]
    inputs = [_field(11, _value_info("coefficients", ["frames", num_shapes])),
              _field(11, _value_info("shapes", [num_shapes, num_coordinates])),
              _field(11, _value_info("neutral", [1, num_coordinates]))]
    if fit:
        nodes += [_field(1, _node("MatMul", ["landmarks", "spread"], ["spread_cv"], "spread")),
                  _field(1, _node("Transpose", ["spread_cv"], ["spread_vc"], "vertex_major",
                                  _attribute_ints("perm", [0, 2, 1]))),
                  _field(1, _node("Flatten", ["spread_vc"], ["spread_flat"], "flatten", _attribute_int("axis", 1))),
                  _field(1, _node("Add", ["dense", "spread_flat"], ["fitted"], "landmark_fit"))]
        inputs += [_field(11, _value_info("landmarks", ["frames", 3, num_landmarks])),
                   _field(11, _value_info("spread", [num_landmarks, num_coordinates // 3]))]
    nodes.append(_field(1, _node("Add", ["fitted" if fit else "dense", "neutral"], ["vertices"], "displace")))
    graph = b"".join(nodes + [_field(2, "facemotion_web_decode")] + inputs
                     + [_field(12, _value_info("vertices", ["frames", num_coordinates]))])
    return _field(1, IR_VERSION) + _field(2, "facemotion") + _field(7, graph) + \
        _field(8, _field(1, "") + _field(2, OPSET))
