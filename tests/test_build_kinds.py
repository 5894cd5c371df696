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


def test_s2d_and_linear_land_on_their_landmarks_rig_reports_its_residual(built):
    """Issue 14 goal 3: decoded landmark vertices within 0.05 mm of the requested landmarks (before the
    landmark fit the stand-in S2D and the fitted linear map miss them by far more)."""
    from facemotion_runtime.decoder_open import open_decoder
    from facemotion_runtime.models import ModelBundle

    out, spec = built
    bundle = ModelBundle.load(out)
    assert bundle.manifest["files"]["landmark_fit.npz"]["kind"] == "landmark_fit"
    rng = np.random.default_rng(1)
    lm = bundle.decoder_contract.landmarks
    x = (rng.normal(0, 1.0, (7, 68, 3)) * np.linspace(0.2, 2.0, 68)[None, :, None]).astype(np.float32)
    for kind in ("s2d", "linear"):
        assert spec["kinds"][kind]["landmark_fit"] == "landmark_fit.npz"
        before = np.abs(open_decoder(bundle, kind, refine=False).decode(x)[:, lm] - x).max()
        after = np.linalg.norm(open_decoder(bundle, kind).decode(x)[:, lm] - x, axis=-1).max()
        assert after < 0.05 < before, (kind, before, after)
    rig = open_decoder(bundle, "rig")
    assert rig.landmark_fit is None and np.abs(rig.decode(x)[:, lm] - x).max() > 0.05


def test_linear_blendshapes_shortcut_equals_the_solve_on_the_corrected_field(built):
    """The linear kind's weights skip the pass over the vertices; with the landmark fit they must still be
    the weights of its (corrected) dense output."""
    from facemotion_runtime.decoder_open import open_decoder
    from facemotion_runtime.models import ModelBundle

    bundle = ModelBundle.load(built[0])
    dec = open_decoder(bundle, "linear")
    dec.settings["blendshapes"] = "dense"
    x = np.random.default_rng(2).normal(0, 1.0, (5, 68, 3)).astype(np.float32)
    dense = dec.decode(x)
    np.testing.assert_allclose(dec.blendshapes(x, dense), dec.weights_from_dense(dense), atol=2e-4)


def test_decoder_quality_measures_before_and_after_on_held_out_frames(built):
    """benchmarks.decoder_quality (what writes docs/results/s2d.json's decoder_quality): the refinements
    take the landmark residual of s2d and linear under 0.05 mm; rig keeps its residual; the markdown block
    replaces itself in docs/s2d.md."""
    from facemotion_runtime.models import ModelBundle

    from benchmarks.decoder_quality import measure, section
    from training.data.procedural import make_rig
    from training.data.recipes import recipes_for
    from training.data.synth.heldout import heldout_frames
    from training.s2d.report_md import MARK, splice

    bundle = ModelBundle.load(built[0])
    held = heldout_frames(make_rig(), KIND_LABELS, recipes_for(KIND_LABELS), subjects=1, seed=7, frame_step=10)
    scores, pics = measure(bundle, held)
    for kind in ("s2d", "linear"):
        before, after = scores[kind]["before"], scores[kind]["after"]
        assert after["landmark_residual_mm"]["max"] < 0.05 < before["landmark_residual_mm"]["max"]
        assert after["roughness_ratio"] > 0 and 0 <= scores[kind]["worse_vertices"] <= 1
    assert scores["rig"]["before"] == {**scores["rig"]["after"], "decode_ms_per_frame":
                                       scores["rig"]["before"]["decode_ms_per_frame"]}
    assert scores["rig"]["after"]["landmark_residual_mm"]["max"] > 0.05
    assert len(pics["frames"]) == 2 and pics["s2d"]["after"].shape == pics["truth"].shape
    q = {"command": "x", "frames": len(held), "subjects": 1, "default": bundle.default_decoder,
         "refine": {"length_mm": 16, "smooth": {}}, "scores": scores, "picture": "p.png"}
    block = section("ours", q)
    doc = "# t\n\n## Figures\n\n## Details\n\nend\n"
    once = splice(doc, block)
    assert once.index(MARK[0]) < once.index("## Details") and splice(once, block) == once
