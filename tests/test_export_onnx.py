"""ONNX export: graph contract (gathers, opset 17, dynamic batch, checker), metadata, manifest, parity."""

from __future__ import annotations

import json

import numpy as np
import onnx
import pytest
import torch
from _standins import (
    LABELS,
    StandInDecoder,
    StandInGenerator,
    build_models,
    cached_models,
    face_mesh,
    prototypes,
)
from facemotion_runtime.models import MANIFEST, parse_decoder, parse_generator, read_manifest, sha256_file

from export.manifest import write_manifest
from export.metadata import read
from export.onnx_export import FORBIDDEN_OPS, OPSET, export_onnx, max_abs_errors, op_types

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return cached_models(tmp_path_factory)


@pytest.mark.parametrize("name", ["decoder.onnx", "generator.onnx"])
def test_graph_contract(models, name):
    model = onnx.load(str(models / name))
    onnx.checker.check_model(model, full_check=True)
    assert model.opset_import[0].version == OPSET
    ops = op_types(models / name)
    assert "Gather" in ops and not ops & FORBIDDEN_OPS
    for value in [*model.graph.input, *model.graph.output]:
        assert value.type.tensor_type.shape.dim[0].dim_param == "batch"
    assert not [i for i in model.graph.initializer if i.data_location == onnx.TensorProto.EXTERNAL]


def test_io_names_and_types(models):
    dec = onnx.load(str(models / "decoder.onnx")).graph
    assert [i.name for i in dec.input] == ["landmark_displacement"] and [o.name for o in dec.output] == ["displacement"]
    gen = onnx.load(str(models / "generator.onnx")).graph
    assert [i.name for i in gen.input] == ["z", "start", "end"]
    assert [i.type.tensor_type.elem_type for i in gen.input] == [onnx.TensorProto.FLOAT, onnx.TensorProto.INT64,
                                                                 onnx.TensorProto.INT64]
    assert [o.name for o in gen.output] == ["srvf", "amplitude"]


def test_metadata_round_trip(models):
    v, f, lm = face_mesh()
    dec = parse_decoder(read(onnx.load(str(models / "decoder.onnx"))))
    assert dec.num_vertices == len(v) and np.array_equal(dec.landmarks, lm)
    gen = parse_generator(read(onnx.load(str(models / "generator.onnx"))))
    assert gen.labels == LABELS and gen.frames == 30 and gen.latent_dim == 128
    np.testing.assert_array_equal(gen.prototypes, prototypes())


def test_manifest_lists_hashes_sizes_and_metadata(models):
    manifest = read_manifest(models)
    assert set(manifest["files"]) == {"decoder.onnx", "generator.onnx", "face.ply"}
    for name, entry in manifest["files"].items():
        assert entry["sha256"] == sha256_file(models / name)
        assert entry["bytes"] == (models / name).stat().st_size
    assert manifest["files"]["face.ply"]["kind"] == "face"
    assert manifest["files"]["decoder.onnx"]["metadata"] == read(onnx.load(str(models / "decoder.onnx")))
    assert json.loads((models / MANIFEST).read_text())["format_version"] == 1


def test_forbidden_ops_are_refused(tmp_path):
    class Scatter(torch.nn.Module):
        def forward(self, x):
            return torch.zeros(x.shape[0], 5).scatter_add(1, torch.zeros(x.shape[0], 3, dtype=torch.int64), x)

    with pytest.raises(ValueError, match="forbidden ops"):
        export_onnx(Scatter(), (torch.ones(2, 3),), tmp_path / "s.onnx", ["x"], ["y"], {})
    assert not (tmp_path / "s.onnx").exists()


def _real_landmark_displacements(batch: int) -> torch.Tensor:
    """A smooth 'expression' of the stand-in face: a jaw-like drop and a squeeze, at several strengths."""
    v, _, lm = face_mesh()
    p = v[lm]
    jaw = np.where(p[:, 1:2] < 0, np.array([0.0, -6.0, 1.0]) * (-p[:, 1:2] / 80.0), 0.0)
    squeeze = -0.05 * p * np.array([1.0, 0.0, 0.0])
    w = np.linspace(0.0, 1.5, batch)[:, None, None]
    return torch.as_tensor(w * jaw + (1.5 - w) * squeeze, dtype=torch.float32)


@pytest.mark.parametrize("batch", [1, 17])
def test_decoder_parity(models, batch):
    v, _, _ = face_mesh()
    dec = StandInDecoder(v)
    rand = torch.randn(batch, 68, 3, generator=torch.Generator().manual_seed(batch)) * 5.0
    for x in (rand, _real_landmark_displacements(batch)):
        err = max_abs_errors(dec, models / "decoder.onnx", {"landmark_displacement": x})
        assert err["displacement"] <= 1e-4


@pytest.mark.parametrize("batch", [1, 17])
def test_generator_parity(models, batch):
    gen = StandInGenerator()
    g = torch.Generator().manual_seed(batch)
    z = torch.randn(batch, 128, generator=g)
    real_pairs = torch.as_tensor([[0, i % len(LABELS)] for i in range(1, batch + 1)])
    for start, end in ((torch.randint(0, 13, (batch,), generator=g), torch.randint(0, 13, (batch,), generator=g)),
                       (real_pairs[:, 0], real_pairs[:, 1])):
        err = max_abs_errors(gen, models / "generator.onnx", {"z": z, "start": start, "end": end})
        assert err["srvf"] <= 1e-5 and err["amplitude"] <= 1e-5


def test_generator_output_is_unit(models):
    import onnxruntime as ort

    sess = ort.InferenceSession(str(models / "generator.onnx"), providers=["CPUExecutionProvider"])
    z = np.random.default_rng(0).standard_normal((5, 128)).astype(np.float32)
    q, amp = sess.run(None, {"z": z, "start": np.zeros(5, np.int64), "end": np.arange(5, dtype=np.int64)})
    assert q.shape == (5, 29, 68, 3) and q.dtype == np.float32 and amp.shape == (5,)
    np.testing.assert_allclose((q.astype(np.float64) ** 2).sum(axis=(1, 2, 3)) / 29, 1.0, atol=1e-5)
    assert np.all(amp > 0)


def test_manifest_rewrite_tracks_changes(tmp_path):
    d = build_models(tmp_path / "m", seed=1)
    before = read_manifest(d)["files"]["face.ply"]["sha256"]
    (d / "face.ply").write_bytes((d / "face.ply").read_bytes() + b"\n")
    write_manifest(d)
    after = read_manifest(d)["files"]["face.ply"]
    assert after["sha256"] != before and after["bytes"] == (d / "face.ply").stat().st_size
