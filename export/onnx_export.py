"""Generic ONNX export: TorchScript exporter (``dynamo=False``), opset 17, dynamic batch axis, checked.

The graph is exported with every input and output's axis 0 named ``batch``, constant-folded, its
contract attached as ``metadata_props``, checked with ``onnx.checker`` (full check, with shape
inference) and written in one file (no external data). Graphs must stay free of the ops the runtime
contract forbids (:data:`FORBIDDEN_OPS`).
"""

from __future__ import annotations

import io
import os
import warnings
from collections.abc import Sequence
from pathlib import Path

import onnx
import torch
from facemotion_runtime._atomic import atomic_path

from .metadata import attach

OPSET = 17
FORBIDDEN_OPS = frozenset({"ScatterND", "ScatterElements", "Scatter", "If", "Loop", "Scan", "NonZero"})


def export_onnx(module: torch.nn.Module, example_inputs: tuple[torch.Tensor, ...], path: str | os.PathLike,
                input_names: Sequence[str], output_names: Sequence[str],
                metadata: dict[str, str]) -> Path:
    """Export ``module`` (eval mode) to ``path``; returns the path. Raises ValueError on forbidden ops."""
    module = module.eval()
    axes = {name: {0: "batch"} for name in [*input_names, *output_names]}
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(module, example_inputs, buf, dynamo=False, opset_version=OPSET,
                          input_names=list(input_names), output_names=list(output_names),
                          dynamic_axes=axes, do_constant_folding=True, export_params=True)
    model = onnx.load_from_string(buf.getvalue())
    bad = sorted({n.op_type for n in model.graph.node} & FORBIDDEN_OPS)
    if bad:
        raise ValueError(f"exported graph uses forbidden ops {bad}; use fixed gathers, no scatter/control flow")
    attach(model, metadata)
    onnx.checker.check_model(model, full_check=True)
    path = Path(path)
    with atomic_path(path) as tmp:
        onnx.save_model(model, str(tmp))
    return path


def op_types(path: str | os.PathLike) -> set[str]:
    """The op types used by an ONNX file's graph."""
    return {n.op_type for n in onnx.load(str(path)).graph.node}


def max_abs_errors(module: torch.nn.Module, path: str | os.PathLike,
                   feeds: dict[str, torch.Tensor]) -> dict[str, float]:
    """Max abs difference, per output, between ``module(*feeds.values())`` (torch) and onnxruntime."""
    import onnxruntime as ort

    with torch.no_grad():
        ref = module.eval()(*feeds.values())
    ref = ref if isinstance(ref, tuple | list) else (ref,)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outs = sess.run(None, {k: v.numpy() for k, v in feeds.items()})
    names = [o.name for o in sess.get_outputs()]
    return {n: float(abs(r.double().numpy() - o.astype("float64")).max()) for n, r, o in zip(names, ref, outs)}
