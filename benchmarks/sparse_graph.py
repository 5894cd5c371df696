"""The fused decoder with onnxruntime's ``SparseToDenseMatMul`` (contrib) for each level's sparse product,
the matrices fed at run time: a measured alternative to the blocked Gather + MatMul of
:mod:`export.fused_graph` (issue 13), not something the runtime loads.

onnxruntime turns a sparse *initializer* into a dense tensor when it loads a model, so ``A_k`` is a graph
input of sparse type here (the fused graph's ``(V, C, B)`` layout otherwise), fed as a CSR ``onnxruntime.SparseTensor`` through ``run_with_ort_values``
(built once, reused by every run). The rest is the fused graph's maths (same :class:`FusedDecoder`); the
output is reordered with one Transpose.

    runner = SparseFedDecoder(fuse(s2d)); runner.run(x)  # (B, 68, 3) -> (B, N, 3)
"""

from __future__ import annotations

import numpy as np

OPSET = 17


def sparse_model(f):
    """The fused maths with one ``SparseToDenseMatMul`` per level, inputs ``landmark_displacement`` and
    ``A1..An`` (sparse float, ``V_fine x S * V_coarse``)."""
    from onnx import TensorProto, helper, numpy_helper

    inits, nodes, inputs = [], [], []

    def const(name, value, dtype=np.float32):
        inits.append(numpy_helper.from_array(np.ascontiguousarray(value, dtype=dtype), name))
        return name

    def node(op, ins, out, domain=None, **attrs):
        nodes.append(helper.make_node(op, ins, [out], name=out, domain=domain, **attrs))
        return out

    k_in = f.first_weight.shape[0]
    x = node("Reshape", ["landmark_displacement", const("flat", np.array([-1, k_in]), np.int64)], "x_flat")
    x = node("Gemm", [x, const("A0", f.first_weight), const("b0", f.first_bias)], "y0")
    x = node("Elu", [x], "h0", alpha=f.elu_alpha)
    x = node("Transpose", [x], "h0_t", perm=[1, 0])  # the fused graph's (V, C, B) layout
    for i, lv in enumerate(f.levels, start=1):
        s, cin, cout = lv.weight.shape
        x = node("Reshape", [x, const(f"vcb{i}", np.array([lv.num_coarse, cin, -1]), np.int64)], f"h{i - 1}_vcb")
        wt = lv.weight.transpose(0, 2, 1).reshape(s * cout, cin)
        z = node("MatMul", [const(f"W{i}", wt), x], f"z{i}")  # (Vc, S*Cout, B): rows c * S + s
        z = node("Reshape", [z, const(f"zshape{i}", np.array([s * lv.num_coarse, -1]), np.int64)], f"z{i}_rows")
        inputs.append(helper.make_sparse_tensor_value_info(f"A{i}", TensorProto.FLOAT, [lv.num_fine, s * lv.num_coarse]))
        y = node("SparseToDenseMatMul", [f"A{i}", z], f"y{i}", domain="com.microsoft")
        x = node("Elu", [y], f"h{i}", alpha=f.elu_alpha) if lv.activation else y
    v = f.num_vertices
    x = node("Reshape", [x, const("v_3_b", np.array([v, 3, -1]), np.int64)], "y_v3b")
    if f.output_rows is not None:  # the last level's rows back in mesh order, as in the fused graph
        x = node("Gather", [x, const("mesh_rows", f.output_rows, np.int32)], "y_mesh", axis=0)
    node("Transpose", [x], "displacement", perm=[2, 0, 1])
    graph = helper.make_graph(
        nodes, "s2d_sparse_fed",
        [helper.make_tensor_value_info("landmark_displacement", TensorProto.FLOAT, ["batch", k_in // 3, 3])] + inputs,
        [helper.make_tensor_value_info("displacement", TensorProto.FLOAT, ["batch", v, 3])], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET), helper.make_opsetid("com.microsoft", 1)])
    model.ir_version = 8
    return model


def csr(lv) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(values, column indices, row pointers)`` of a level's matrix (zero padding dropped), its columns the
    rows ``c * S + s`` of the ``(V, C, B)`` layout's ``Z``."""
    s, nc = lv.weight.shape[0], lv.num_coarse
    rows, vals = (lv.rows % nc) * s + lv.rows // nc, lv.values
    keep = vals != 0.0
    indptr = np.concatenate([[0], np.cumsum(keep.sum(1))]).astype(np.int64)
    cols, data = rows[keep], vals[keep]
    order = np.lexsort((cols, np.repeat(np.arange(len(rows)), keep.sum(1))))  # columns sorted within each row
    return data[order].astype(np.float32), cols[order].astype(np.int64), indptr


class SparseFedDecoder:
    """One single-threaded session of :func:`sparse_model` with its sparse matrices, :meth:`run` like a decoder."""

    def __init__(self, f):
        import onnxruntime as ort
        from facemotion_runtime.session import session_options

        self.session = ort.InferenceSession(sparse_model(f).SerializeToString(), session_options(1),
                                            providers=["CPUExecutionProvider"])
        self.feeds = {}
        for i, lv in enumerate(f.levels, start=1):
            vals, cols, indptr = csr(lv)
            shape = np.array([lv.num_fine, lv.weight.shape[0] * lv.num_coarse], np.int64)
            st = ort.SparseTensor.sparse_csr_from_numpy(shape, vals, cols, indptr, ort.OrtDevice.make("cpu", 0))
            self.feeds[f"A{i}"] = ort.OrtValue.ort_value_from_sparse_tensor(st)
            self._keep = getattr(self, "_keep", []) + [(vals, cols, indptr)]  # the OrtValues view these arrays
        self._ortvalue = ort.OrtValue

    def run(self, x: np.ndarray) -> np.ndarray:
        feeds = dict(self.feeds)
        feeds["landmark_displacement"] = self._ortvalue.ortvalue_from_numpy(np.ascontiguousarray(x, np.float32))
        return self.session.run_with_ort_values(["displacement"], feeds)[0].numpy()
