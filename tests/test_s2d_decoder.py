"""S2D-Dec layers, decoder (shapes, FLOPs, gather-only ONNX graph) and losses."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from training.s2d.decoder import S2DDecoder
from training.s2d.hierarchy import build_hierarchy
from training.s2d.layers import SpiralConv, Upsample
from training.s2d.losses import S2DLoss, landmark_weights, mean_edge_length
from training.toy import half_sphere

CHANNELS = (32, 16, 16, 8)


@pytest.fixture(scope="module")
def hier():
    return build_hierarchy(*half_sphere(), levels=3, cache=False)


def test_spiral_conv_matches_explicit_sum():
    torch.manual_seed(0)
    idx = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1], [3, 0, 2]])
    conv = SpiralConv(2, 5, idx)
    x = torch.randn(3, 4, 2)
    w = conv.linear.weight.reshape(5, 3, 2)  # (out, L, C_in): concatenation order is spiral position-major
    ref = torch.einsum("bvlc,olc->bvo", x[:, torch.from_numpy(idx)], w) + conv.linear.bias
    torch.testing.assert_close(conv(x), ref)
    assert conv.flops() == 2 * 4 * 3 * 2 * 5 + 4 * 5


def test_upsample_matches_dense_matrix(hier):
    up = Upsample(hier.up_idx[0], hier.up_w[0])
    n_f, n_c = hier.sizes[0], hier.sizes[1]
    dense = np.zeros((n_f, n_c), np.float32)
    np.add.at(dense, (np.repeat(np.arange(n_f), 3), hier.up_idx[0].ravel()), hier.up_w[0].ravel())
    x = torch.randn(2, n_c, 4)
    torch.testing.assert_close(up(x), torch.einsum("fc,bcd->bfd", torch.from_numpy(dense), x))


def test_decoder_shapes_scaling_and_flops(hier):
    torch.manual_seed(0)
    dec = S2DDecoder(hier, channels=CHANNELS, in_scale=2.0, out_scale=3.0)
    x = torch.randn(5, 68, 3)
    y = dec(x)
    assert y.shape == (5, hier.sizes[0], 3) and y.dtype == torch.float32
    # the stored scales act as fixed input/output normalisation
    dec1 = S2DDecoder(hier, channels=CHANNELS)
    dec1.load_state_dict({**dec.state_dict(), "in_scale": torch.tensor(1.0), "out_scale": torch.tensor(1.0)})
    torch.testing.assert_close(y, 3.0 * dec1(x / 2.0))
    # convs at levels 3, 2, 1, 0, 0 of widths 32->16->16->8->3; ups to levels 2, 1, 0
    assert [c.num_vertices for c in dec.convs] == [hier.sizes[3], hier.sizes[2], hier.sizes[1], hier.sizes[0]]
    s, L = hier.sizes, 9
    expect_mm = (204 * s[3] * 32 + L * (s[3] * 32 * 16 + s[2] * 16 * 16 + s[1] * 16 * 8 + s[0] * 8 * 3))
    flops = dec.flops_per_frame()
    assert 2 * expect_mm < flops < 2 * expect_mm + 20 * sum(s) * 32
    with pytest.raises(ValueError, match="channels"):
        S2DDecoder(hier, channels=(128, 64, 32, 32, 16))


def test_default_decoder_paper_widths(hier):
    h4 = build_hierarchy(*half_sphere(5), levels=4, cache=False)
    dec = S2DDecoder(h4)
    assert [(c.in_channels, c.out_channels) for c in dec.convs] == [(128, 64), (64, 32), (32, 32), (32, 16), (16, 3)]
    assert dec.fc.out_features == h4.sizes[4] * 128


def test_onnx_graph_is_gather_only_and_matches(hier, tmp_path):
    onnx = pytest.importorskip("onnx")
    ort = pytest.importorskip("onnxruntime")
    torch.manual_seed(1)
    dec = S2DDecoder(hier, channels=CHANNELS, in_scale=1.7, out_scale=0.6).eval()
    path = tmp_path / "dec.onnx"
    torch.onnx.export(dec, (torch.randn(2, 68, 3),), path, input_names=["landmark_displacement"],
                      output_names=["displacement"], dynamo=False, opset_version=17,
                      dynamic_axes={"landmark_displacement": {0: "B"}, "displacement": {0: "B"}})
    ops = {n.op_type for n in onnx.load(path).graph.node}
    allowed = {"Gather", "Gemm", "MatMul", "Add", "Mul", "Div", "ReduceSum", "Reshape", "Elu", "Constant",
               "Shape", "Concat", "Unsqueeze", "Identity", "Slice", "Squeeze", "Cast"}
    assert ops <= allowed, ops - allowed
    assert not any("Scatter" in o or "Sparse" in o or o in ("If", "Loop") for o in ops)
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = torch.randn(3, 68, 3)
    out = sess.run(["displacement"], {"landmark_displacement": x.numpy()})[0]
    np.testing.assert_allclose(out, dec(x).detach().numpy(), atol=1e-4)


def test_landmark_weights_in_unit_interval():
    v, f = half_sphere()
    lm = np.arange(0, len(v), len(v) // 68)[:68]
    w = landmark_weights(v, lm, f)
    assert w.shape == (len(v),) and w.dtype == np.float32
    assert np.all((w > 0) & (w <= 1))
    np.testing.assert_array_equal(w[lm], 1.0)
    edge = mean_edge_length(v, f)
    d = np.min(np.linalg.norm(v[:, None] - v[lm][None], axis=2), axis=1)
    np.testing.assert_array_equal(w[d <= edge], 1.0)  # within one edge of a landmark
    far = d > edge
    np.testing.assert_allclose(w[far], edge / d[far], rtol=1e-5)  # 1/d beyond, rescaled
    assert w.min() < 0.5


def test_loss_modes():
    torch.manual_seed(0)
    pred, gt = torch.randn(2, 10, 3), torch.randn(2, 10, 3)
    w = np.linspace(0.1, 1.0, 10).astype(np.float32)
    l1 = (pred - gt).abs().mean()
    dr, _ = S2DLoss(w, "dr")(pred, gt)
    torch.testing.assert_close(dr, l1)
    pr, parts = S2DLoss(w, "dr+pr")(pred, gt)
    torch.testing.assert_close(pr, 1.1 * l1)
    wpr, parts = S2DLoss(w, "dr+wpr")(pred, gt)
    ref = ((pred - gt).abs() * torch.from_numpy(w)[None, :, None]).mean()
    torch.testing.assert_close(wpr, l1 + 0.1 * ref)
    assert parts["pr"] == pytest.approx(float(ref), rel=1e-6)
    with pytest.raises(ValueError):
        S2DLoss(None, "dr+wpr")
