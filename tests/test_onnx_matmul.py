"""The rig evaluation on onnxruntime: a hand-written one-node ONNX model, chunked over concurrent runs."""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime.onnx_matmul import MatMulModel, matmul_model_bytes


def test_hand_written_model_is_valid_onnx():
    onnx = pytest.importorskip("onnx")
    model = onnx.load_from_string(matmul_model_bytes(52))
    onnx.checker.check_model(model, full_check=True)
    assert [n.op_type for n in model.graph.node] == ["MatMul"]
    assert [i.name for i in model.graph.input] == ["x", "W"] and not model.graph.initializer
    dims = [[d.dim_value or d.dim_param for d in i.type.tensor_type.shape.dim] for i in model.graph.input]
    assert dims == [["batch", 52], [52, "cols"]]


@pytest.mark.parametrize("frames", [1, 5, 30, 67])
def test_product_matches_numpy_and_not_the_worker_count(frames):
    rng = np.random.default_rng(frames)
    shapes = rng.normal(size=(52, 3 * 700)).astype(np.float32)
    w = rng.uniform(0, 1, (frames, 52)).astype(np.float32)
    ref = MatMulModel(shapes, workers=1)(w)
    assert ref.shape == (frames, 3 * 700) and ref.dtype == np.float32
    np.testing.assert_allclose(ref, w.astype(np.float64) @ shapes, rtol=1e-5, atol=1e-4)
    for workers in (2, 3, 8):
        assert np.array_equal(MatMulModel(shapes, workers=workers)(w), ref), workers


def test_no_frames_give_an_empty_product():
    assert MatMulModel(np.ones((52, 9), np.float32))(np.zeros((0, 52))).shape == (0, 9)
