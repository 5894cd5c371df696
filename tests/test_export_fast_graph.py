"""The FastS2D export graph: same function as S2DDecoder (<= 1e-4 mm), faster op mix, used by the export."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch
from facemotion_runtime.mesh_io import faces_hash, read_mesh

from export.export_decoder import PARITY_MM, check_parity, export_decoder, export_decoder_checkpoint
from export.fast_graph import FastS2D
from export.onnx_export import max_abs_errors, op_types
from training.s2d.checkpoint import hierarchy_to_tensors, save_checkpoint
from training.s2d.decoder import S2DDecoder
from training.s2d.hierarchy import build_hierarchy
from training.toy import half_sphere


@pytest.fixture(scope="module")
def toy():
    torch.manual_seed(0)
    v, f = half_sphere(subdivisions=3)
    h = build_hierarchy(v, f, 3, 4, 9, 1)
    dec = S2DDecoder(h, channels=(32, 16, 16, 8), in_scale=2.0, out_scale=3.0).eval()
    with torch.no_grad():  # trained-like scale: non-zero biases everywhere
        for p in dec.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return dec, h, v, f


@pytest.fixture(scope="module")
def decoder(toy):
    return toy[0]


def test_same_function_in_torch(decoder):
    x = torch.randn(4, 68, 3) * 3
    with torch.no_grad():
        ref, fast = decoder(x), FastS2D(decoder)(x)
    assert fast.shape == ref.shape
    assert float((fast - ref).abs().max()) <= 1e-4 * max(1.0, float(ref.abs().max()))


def test_exported_graph_matches_torch_and_drops_reducesum(decoder, tmp_path):
    fast = FastS2D(decoder)
    lm = np.arange(68, dtype=np.int64)
    path = export_decoder(fast, tmp_path / "d.onnx", num_vertices=decoder.num_vertices, topology_hash="x",
                          landmarks=lm)
    ops = op_types(path)
    assert "ReduceSum" not in ops and {"Gather", "MatMul"} <= ops
    for batch in (1, 3, 17):  # dynamic batch
        x = torch.randn(batch, 68, 3) * 3
        err = max_abs_errors(decoder, path, {"landmark_displacement": x})["displacement"]
        assert err <= PARITY_MM
    assert check_parity(decoder, path, 68) <= PARITY_MM
    graph = onnx.load(str(path)).graph
    floats = [t for t in graph.initializer if t.data_type not in (onnx.TensorProto.INT64,)]
    assert all(t.data_type == onnx.TensorProto.FLOAT for t in floats)


def test_parity_check_refuses_a_different_function(decoder, tmp_path):
    path = export_decoder(decoder, tmp_path / "d.onnx", num_vertices=decoder.num_vertices, topology_hash="x",
                          landmarks=np.arange(68))

    class Off(torch.nn.Module):
        def forward(self, x):
            return decoder(x) + 1e-3

    with pytest.raises(ValueError, match="differs from torch"):
        check_parity(Off(), path, 68)


def test_linear_first_where_channels_shrink(decoder):
    fast = FastS2D(decoder)
    widths = [(c.in_channels, c.out_channels) for c in decoder.convs]
    for (cin, cout), mode in zip(widths, fast.modes):
        assert (mode != "gather-first") == (cout < cin)


def test_checkpoint_export_default_and_plain_graphs_match_torch(toy, tmp_path):
    dec, h, v, f = toy
    lm = np.linspace(0, len(v) - 1, 68).astype(np.int64)
    ckpt = save_checkpoint(tmp_path / "best.pt", {
        "config": dec.config(), "hierarchy": hierarchy_to_tensors(h), "state_dict": dec.state_dict(),
        "faces": torch.from_numpy(f), "neutral": torch.from_numpy(v), "landmarks": torch.from_numpy(lm),
        "num_vertices": len(v), "topology_hash": faces_hash(f, len(v))})
    fast = export_decoder_checkpoint(ckpt, tmp_path / "fast.onnx", face=tmp_path / "face.ply")
    plain = export_decoder_checkpoint(ckpt, tmp_path / "plain.onnx", fast=False)
    assert "ReduceSum" in op_types(plain) and "ReduceSum" not in op_types(fast)
    x = torch.randn(6, 68, 3) * 3
    for path in (fast, plain):
        assert max_abs_errors(dec, path, {"landmark_displacement": x})["displacement"] <= PARITY_MM
    assert read_mesh(tmp_path / "face.ply").topology_hash == faces_hash(f, len(v))
