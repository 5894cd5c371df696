"""The decoder contract's three kinds (s2d, linear, rig) on a stand-in bundle, and Sequence.blendshapes."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from _standins import add_arkit_kinds, cached_models, standin_arkit_rig
from facemotion_runtime import FaceMotion
from facemotion_runtime.arkit_names import ARKIT_INDEX, ARKIT_NAMES
from facemotion_runtime.errors import FaceMotionError, InputError, ModelError
from facemotion_runtime.sequence import Sequence

LABELS = ["neutral", "high_smile", "mouth_open", "neutral"]


@pytest.fixture(scope="module")
def kinds_dir(tmp_path_factory):
    src = cached_models(tmp_path_factory)
    return add_arkit_kinds(shutil.copytree(src, tmp_path_factory.mktemp("kinds") / "models"))


@pytest.fixture
def plain_dir(tmp_path_factory, tmp_path):
    return shutil.copytree(cached_models(tmp_path_factory), tmp_path / "models")


def test_bundle_declares_kinds_and_default(kinds_dir):
    fm = FaceMotion.load(kinds_dir, threads=1)
    assert fm.bundle.decoder_kinds == ["linear", "rig", "s2d"]
    assert fm.bundle.default_decoder == "rig" and fm.decoder.kind == "rig"
    manifest = json.loads((kinds_dir / "manifest.json").read_text())
    assert manifest["files"]["rig.npz"]["kind"] == "rig" and manifest["files"]["linear.npz"]["kind"] == "linear"
    for kind in ("s2d", "linear", "rig"):
        assert FaceMotion.load(kinds_dir, threads=1, decoder=kind).decoder.kind == kind


@pytest.mark.parametrize("kind", ["s2d", "linear", "rig"])
def test_every_kind_generates_with_blendshapes(kinds_dir, kind):
    fm = FaceMotion.load(kinds_dir, threads=1, decoder=kind)
    seq = fm.generate(LABELS, seed=1, frames=10)
    assert seq.vertices.shape == (28, 162, 3)
    w = seq.blendshapes
    assert w.shape == (28, 52) and w.dtype == np.float32
    assert w.min() >= 0 and w.max() <= 1 and w.max() > 0.05  # the motion moves the weights
    assert np.all(w[:, ARKIT_INDEX["tongueOut"]] == 0)
    assert seq.blendshape_names == ARKIT_NAMES
    chunks = list(fm.generate_chunks(LABELS, seed=1, frames=10, chunk=8))
    np.testing.assert_allclose(np.concatenate([c.blendshapes for c in chunks]), w, atol=1e-5)


def test_rig_kind_frames_are_the_rig_driven_by_its_weights(kinds_dir):
    fm = FaceMotion.load(kinds_dir, threads=1, decoder="rig")
    seq = fm.generate(LABELS, seed=2, frames=10)
    rig = fm.bundle.arkit_rig()
    np.testing.assert_allclose(seq.vertices - fm.face.vertices[None], rig.evaluate(seq.blendshapes), atol=1e-3)


def test_rig_kind_recovers_weights_of_a_rig_pose(kinds_dir):
    fm = FaceMotion.load(kinds_dir, threads=1, decoder="rig")
    rig = fm.bundle.arkit_rig()  # the stored (quantised) shapes
    assert np.linalg.norm(rig.deltas - standin_arkit_rig().deltas, axis=-1).max() <= 0.01
    truth = np.clip(np.random.default_rng(0).uniform(-0.3, 0.9, (6, 52)), 0, 1)
    truth[:, ~rig.present] = 0
    lm_disp = rig.evaluate(truth)[:, rig.landmarks]
    np.testing.assert_allclose(fm.blendshapes(lm_disp), truth, atol=1e-3)
    np.testing.assert_allclose(fm.decode(lm_disp), rig.evaluate(truth), atol=1e-3)


def test_s2d_kind_is_the_onnx_decoder(kinds_dir):
    fm = FaceMotion.load(kinds_dir, threads=1, decoder="s2d")
    d = np.random.default_rng(1).normal(0, 2, (5, 68, 3)).astype(np.float32)
    ref = fm.bundle.decoder.run(None, {"landmark_displacement": d})[0]
    np.testing.assert_allclose(fm.decode(d), ref, atol=1e-5)


def test_linear_kind_is_its_map_on_the_shapes(kinds_dir):
    fm = FaceMotion.load(kinds_dir, threads=1, decoder="linear")
    with np.load(kinds_dir / "linear.npz") as z:
        m = z["map"]
    d = np.random.default_rng(2).normal(0, 2, (4, 68, 3)).astype(np.float32)
    np.testing.assert_allclose(fm.decode(d), fm.bundle.arkit_rig().evaluate(d.reshape(4, -1) @ m), atol=1e-4)


def test_unknown_or_missing_kind_is_one_clear_error(kinds_dir, plain_dir):
    with pytest.raises(InputError, match="unknown decoder kind 'pca'.*s2d, linear, rig"):
        FaceMotion.load(kinds_dir, decoder="pca")
    with pytest.raises(InputError, match="no 'rig' decoder; it has s2d"):
        FaceMotion.load(plain_dir, decoder="rig")


def test_bundle_without_rig_has_s2d_and_no_blendshapes(plain_dir):
    fm = FaceMotion.load(plain_dir, threads=1)
    assert fm.bundle.decoder_kinds == ["s2d"] and fm.decoder.kind == "s2d"
    assert fm.generate(["neutral", "high_smile"], seed=0, frames=5).blendshapes is None


def test_tampered_rig_file_is_named(kinds_dir, tmp_path):
    bad = shutil.copytree(kinds_dir, tmp_path / "bad")
    with open(bad / "rig.npz", "r+b") as fh:
        fh.seek(100)
        fh.write(b"\x00\x01\x02")
    with pytest.raises(ModelError, match="rig.npz"):
        FaceMotion.load(bad)


def test_bad_decoders_section_is_a_model_error(kinds_dir, tmp_path):
    bad = shutil.copytree(kinds_dir, tmp_path / "bad")
    manifest = json.loads((bad / "manifest.json").read_text())
    manifest["decoders"]["default"] = "pca"
    (bad / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="decoders section"):
        FaceMotion.load(bad)


@pytest.mark.parametrize("kind", ["s2d", "linear", "rig"])
@pytest.mark.parametrize(("bad", "found"), [(np.nan, "NaN or inf"), (1e12, "a coordinate of")])
def test_frames_a_decoder_got_wrong_are_one_model_error(kinds_dir, kind, bad, found):
    """Every kind checks the frames it makes (``decode_onto``; the sequence does not scan them again): a decoder
    whose output is NaN or absurdly large is named, not passed on as a face."""
    fm = FaceMotion.load(kinds_dir, threads=2, decoder=kind)
    assert np.isfinite(fm.generate(LABELS, seed=1, frames=10).vertices).all()
    if kind == "s2d":  # past the onnxruntime run's own NaN check: the refinement, say
        refine = fm.decoder.refine
        fm.decoder.refine = lambda dense, d: refine(dense, d) + np.float32(bad)
    else:  # the shapes' product, block by block in its workers
        for block in fm.decoder.matmul.blocks:
            block *= np.float32(bad)
    with pytest.raises(ModelError, match=f"the {kind} decoder produced {found}"):
        fm.generate(LABELS, seed=1, frames=10)


def test_sequence_checks_its_vertices_unless_told_they_were_checked():
    f = np.array([[0, 1, 2], [0, 2, 3]])
    v = np.zeros((2, 4, 3), np.float32)
    v[1, 2, 0] = np.nan
    with pytest.raises(FaceMotionError, match="NaN or inf"):
        Sequence(v, f, [0])
    assert np.isnan(Sequence(v, f, [0], checked=True).vertices).sum() == 1  # the caller's word: no scan


def test_sequence_rejects_bad_blendshapes():
    v = np.zeros((3, 4, 3), np.float32)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    with pytest.raises(InputError, match=r"\(3, 52\)"):
        Sequence(v, f, [0], blendshapes=np.zeros((2, 52)))
    with pytest.raises(InputError, match="outside"):
        Sequence(v, f, [0], blendshapes=np.full((3, 52), 1.5))
    assert Sequence(v, f, [0], blendshapes=np.full((3, 52), 0.5)).blendshapes.dtype == np.float32


def test_vrm_preset_names_are_accepted(plain_dir):
    from facemotion_runtime.errors import LabelError
    from facemotion_runtime.label_names import VRM_PRESETS, resolve_label

    labels = ["neutral", "high_smile", "happy", "angry", "sad", "surprise"]
    assert {v: resolve_label(v, labels) for v in ("happy", "angry", "sad", "surprised", "relaxed")} == \
        {"happy": "happy", "angry": "angry", "sad": "sad", "surprised": "surprise", "relaxed": "high_smile"}
    assert resolve_label("Surprised", labels) == "surprise" and set(VRM_PRESETS) >= {"happy", "relaxed"}
    fm = FaceMotion.load(plain_dir, threads=1)  # stand-in: CoMA labels only
    seq = fm.generate(["neutral", "relaxed"], seed=0, frames=5)
    assert seq.labels[-1] == "high_smile"
    with pytest.raises(LabelError, match="unknown label 'sad'"):
        fm.generate(["neutral", "sad"], seed=0, frames=5)
