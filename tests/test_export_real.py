"""Export of the real networks (training.s2d S2DDecoder, training.gan ExportGenerator): contract and parity.

Untrained (seeded) networks on a small mesh: export correctness does not depend on the weights. The
shipped, trained models are checked by ``python -m export.build_default_models`` (docs/results).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from facemotion_runtime.mesh_io import faces_hash

from export.export_decoder import export_decoder
from export.export_generator import export_generator
from export.onnx_export import FORBIDDEN_OPS, max_abs_errors, op_types

torch.set_num_threads(1)
LABELS = ["neutral", "bareteeth", "cheeks_in", "eyebrow", "high_smile"]


@pytest.fixture(scope="module")
def decoder(tmp_path_factory):
    from training.s2d.decoder import S2DDecoder
    from training.s2d.hierarchy import build_hierarchy

    ico = trimesh.creation.icosphere(subdivisions=3, radius=80.0)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    torch.manual_seed(0)
    h = build_hierarchy(v, f, levels=2, factor=4, spiral_length=9, cache=False)
    dec = S2DDecoder(h, channels=(16, 8, 8), in_scale=2.0, out_scale=3.0).eval()
    lm = np.sort(np.random.default_rng(0).choice(len(v), 68, replace=False))
    path = export_decoder(dec, tmp_path_factory.mktemp("real") / "decoder.onnx", num_vertices=len(v),
                          topology_hash=faces_hash(f, len(v)), landmarks=lm)
    return dec, path, v, lm


@pytest.fixture(scope="module")
def generator(tmp_path_factory):
    from training.gan.models import ExportGenerator, Generator, ModelConfig

    torch.manual_seed(0)
    p = torch.randn(29, 68, 3, dtype=torch.float64)
    p = p / (p.pow(2).sum() / 29).sqrt()
    cfg = ModelConfig(num_labels=len(LABELS), gen_channels=16, gen_hidden=32, amp_hidden=16)
    gen = ExportGenerator(Generator(cfg, p.float()), log_amp_mean=-1.0, log_amp_std=0.5).eval()
    protos = np.random.default_rng(1).normal(0, 0.01, (len(LABELS), 68, 3))
    path = export_generator(gen, tmp_path_factory.mktemp("realgen") / "generator.onnx", labels=LABELS,
                            prototypes=protos)
    return gen, path


def test_decoder_graph_is_gathers(decoder):
    ops = op_types(decoder[1])
    assert "Gather" in ops and not ops & FORBIDDEN_OPS


@pytest.mark.parametrize("batch", [1, 17])
def test_decoder_parity(decoder, batch):
    dec, path, v, lm = decoder
    rand = torch.randn(batch, 68, 3, generator=torch.Generator().manual_seed(batch)) * 4.0
    # a 'real' input: a smooth deformation of the mesh, sampled at its landmarks
    w = torch.linspace(0, 1, batch)[:, None, None]
    smooth = torch.as_tensor(np.sin(v[lm] / 20.0) * 3.0, dtype=torch.float32)[None] * w
    for x in (rand, smooth):
        assert max_abs_errors(dec, path, {"landmark_displacement": x})["displacement"] <= 1e-4


@pytest.mark.parametrize("batch", [1, 17])
def test_generator_parity(generator, batch):
    gen, path = generator
    g = torch.Generator().manual_seed(batch)
    z = torch.randn(batch, 128, generator=g)
    start = torch.randint(0, len(LABELS), (batch,), generator=g)
    end = torch.randint(0, len(LABELS), (batch,), generator=g)
    err = max_abs_errors(gen, path, {"z": z, "start": start, "end": end})
    assert err["srvf"] <= 1e-5
    with torch.no_grad():
        amp = gen(z, start, end)[1]
    assert err["amplitude"] <= 1e-5 * max(1.0, float(amp.abs().max()))
