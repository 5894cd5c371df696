"""The build's decoder-kinds step (export.build_kinds) on the procedural rig (no ../shared), small.

A deliberately poor S2D stand-in (a random linear map in the real ONNX contract) stands beside the fitted
``linear`` and ``rig`` kinds; the step must score all three on held-out subjects with known weights, pick
the most accurate as the default and write files the runtime loads.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from _standins import LABELS, StandInGenerator, prototypes
from facemotion_runtime import FaceMotion
from facemotion_runtime.mesh_io import faces_hash

KIND_LABELS = ["neutral", "high_smile", "mouth_open", "eyebrow"]


class _LinearDecoder(torch.nn.Module):
    def __init__(self, n: int):
        super().__init__()
        torch.manual_seed(0)
        self.n = n
        self.fc = torch.nn.Linear(204, n * 3)
        with torch.no_grad():
            self.fc.weight.mul_(0.05)

    def forward(self, landmark_displacement):
        return self.fc(landmark_displacement.reshape(-1, 204)).reshape(-1, self.n, 3)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from export.build_kinds import build_kinds
    from export.export_decoder import export_decoder, write_face
    from export.export_generator import export_generator
    from export.manifest import write_manifest
    from training.data.procedural import make_rig
    from training.data.recipes import recipes_for
    from training.data.synth.generate import synthesise
    from training.data.synth.presets import Preset

    rig = make_rig()
    recipes = recipes_for(KIND_LABELS)
    data = synthesise(rig, 3, KIND_LABELS, recipes, seed=0, frame_step=3, progress=False)
    out = tmp_path_factory.mktemp("kinds-ours")
    n = rig.num_vertices
    export_decoder(_LinearDecoder(n), out / "decoder.onnx", num_vertices=n, topology_hash=faces_hash(rig.faces, n),
                   landmarks=rig.landmarks, training_data="test", training_command="tests/test_build_kinds.py")
    write_face(out / "face.ply", rig.neutral, rig.faces)
    export_generator(StandInGenerator(), out / "generator.onnx", labels=LABELS, prototypes=prototypes(),
                     training_data="stand-in", training_command="tests/test_build_kinds.py")
    spec, files = build_kinds(out, rig, data, Preset("test", 3, KIND_LABELS, recipes), "procedural",
                              pca_k=20, heldout_subjects=1, heldout_step=8)
    write_manifest(out, ["generator.onnx", "decoder.onnx", "face.ply", *files], {"decoders": spec})
    return out, spec


def test_kinds_are_scored_and_the_most_accurate_is_default(built):
    _, spec = built
    scores = spec["scores"]
    dense = {k: scores[k]["dense_mm"] for k in ("s2d", "linear", "rig")}
    assert spec["default"] == min(dense, key=dense.get) != "s2d"  # the random S2D stand-in is worst
    assert scores["seed"] == 1000 and scores["frames"] > 20 and scores["pca20_mm"] > 0
    # held-out subjects with known weights: the rig kind's landmark solve recovers them closely
    assert scores["rig"]["landmarks"]["weight_mae"] < 0.03
    assert scores["rig"]["dense_mm"] < 0.3 and scores["linear"]["dense_mm"] < 0.3
    assert set(spec["kinds"]["rig"]["unseen"]) >= {"tongueOut"}
    for kind in ("s2d", "linear"):
        assert spec["kinds"][kind]["blendshapes"] in ("dense", "landmarks")
    assert spec["kinds"]["s2d"]["blendshapes"] == "landmarks"  # a poor dense output makes poor weights


def test_runtime_loads_every_built_kind(built):
    out, spec = built
    fm = FaceMotion.load(out, threads=1)
    assert fm.decoder.kind == spec["default"] and fm.bundle.decoder_kinds == ["linear", "rig", "s2d"]
    for kind in ("s2d", "linear", "rig"):
        seq = FaceMotion.load(out, threads=1, decoder=kind).generate(["neutral", "high_smile"], seed=0, frames=6)
        assert seq.blendshapes.shape == (6, 52) and np.isfinite(seq.vertices).all()
