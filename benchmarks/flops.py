"""FLOPs per frame of an ONNX model, counted from its graph at batch 1 (shapes from onnxruntime).

* ``matmul``: MatMul / Gemm / Conv: 2 x MACs (the Linear layers and spiral convolutions of S2D-Dec,
  whose gather + linear is a MatMul on the gathered features; the generator's 1D convolutions).
* ``elementwise``: one FLOP per output element of Mul / Add / Sub / Div and activations (the weighted
  sums of the up-sampling: ``<= 3`` multiplies + adds per vertex and channel, biases, ELU ...).
* Gathers, reshapes and copies move memory and count zero.
The sum is the ``total``. All intermediate shapes come from one onnxruntime run at batch 1 with every
node output exposed, so no symbolic shape inference is needed.
"""

from __future__ import annotations

import os

import numpy as np

MATMUL = {"MatMul", "Gemm", "Conv"}
ELEMENTWISE = {"Mul", "Add", "Sub", "Div", "Elu", "Relu", "LeakyRelu", "Tanh", "Sigmoid", "Exp", "Sqrt",
               "Pow", "Neg", "Abs", "Sin", "Cos", "ReduceSum", "ReduceMean", "Max", "Min", "Where", "Clip"}


def _exposed_run(path: str | os.PathLike, feeds: dict[str, np.ndarray]):
    import onnx
    import onnxruntime as ort

    model = onnx.load(str(path))
    known = {o.name for o in model.graph.output}
    for node in model.graph.node:
        for name in node.output:
            if name and name not in known:
                model.graph.output.append(onnx.ValueInfoProto(name=name))
                known.add(name)
    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    opts.intra_op_num_threads = 1
    opts.log_severity_level = 3
    sess = ort.InferenceSession(model.SerializeToString(), opts, providers=["CPUExecutionProvider"])
    names = [o.name for o in sess.get_outputs()]
    values = dict(zip(names, sess.run(names, feeds)))
    shapes = {k: np.shape(v) for k, v in values.items()}
    shapes.update({k: np.shape(v) for k, v in feeds.items()})
    for init in model.graph.initializer:
        shapes[init.name] = tuple(init.dims)
    return model, shapes


def onnx_flops(path: str | os.PathLike, feeds: dict[str, np.ndarray]) -> dict[str, float]:
    """FLOPs of one run of the model on ``feeds`` (give batch-1 feeds for per-frame FLOPs)."""
    model, shapes = _exposed_run(path, feeds)
    mm = ew = 0.0
    for node in model.graph.node:
        out = shapes.get(node.output[0])
        if out is None:
            continue
        size = float(np.prod(out)) if len(out) else 1.0
        if node.op_type == "MatMul":
            a = shapes[node.input[0]]
            mm += 2.0 * size * a[-1]
        elif node.op_type == "Gemm":
            a = shapes[node.input[0]]
            trans_a = next((at.i for at in node.attribute if at.name == "transA"), 0)
            mm += 2.0 * size * (a[0] if trans_a else a[-1])
        elif node.op_type == "Conv":
            w = shapes[node.input[1]]  # (C_out, C_in / groups, k...)
            mm += 2.0 * size * float(np.prod(w[1:]))
        elif node.op_type in ELEMENTWISE:
            ew += size
    return {"matmul": mm, "elementwise": ew, "total": mm + ew}


def decoder_flops_per_frame(path: str | os.PathLike, num_landmarks: int = 68) -> dict[str, float]:
    """Per-frame FLOPs of an S2D decoder ONNX (input ``landmark_displacement`` (1, 68, 3))."""
    feeds = {"landmark_displacement": np.zeros((1, num_landmarks, 3), dtype=np.float32)}
    return onnx_flops(path, feeds)
