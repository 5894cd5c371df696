"""Retargeting ARKit weights onto a character: playback, untouched file contents, validator, report, CLI."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
from _character import build_character
from facemotion_runtime.arkit_files import write_arkit_json
from facemotion_runtime.arkit_names import ARKIT_INDEX, ARKIT_NAMES
from facemotion_runtime.cli import main
from facemotion_runtime.errors import InputError
from facemotion_runtime.glb_io import accessor_array, read_glb_chunks
from facemotion_runtime.retarget import arkit_key, match_target, retarget_glb
from test_gltf import _validate

NEW = ("animations", "accessors", "bufferViews", "buffers")


def _rig(kind: str):
    if kind == "ict":
        from conftest import ICT_DIR

        if not (ICT_DIR / "neutral.obj").is_file():
            pytest.skip(f"ICT-FaceKit data not found at {ICT_DIR} (it lives in ../shared/data/ict-face)")
        from training.data.rig_files import load_ict_rig

        rig = load_ict_rig()
        return rig.neutral + rig.identity_basis[7], rig  # another identity than the default face
    from training.data.procedural import make_rig

    rig = make_rig()
    return rig.neutral + rig.identity_basis[3], rig


@pytest.fixture(scope="module", params=["procedural", "ict"])
def character(request, tmp_path_factory):
    neutral, rig = _rig(request.param)
    path = tmp_path_factory.mktemp(request.param) / "avatar.glb"
    return build_character(path, neutral, rig.faces, rig.shape_names, rig.shape_deltas), rig


def _weights(t: int = 45, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, (t, 52)).astype(np.float32)


def _expected(name: str, w: np.ndarray) -> np.ndarray:
    return w[:, list(match_target(name))].mean(1)


def test_playback_equals_weights(character, tmp_path):
    path, rig = character
    w = _weights()
    report = retarget_glb(path, w, 30.0, tmp_path / "animated.glb", name="talk")
    gltf, binary = read_glb_chunks(report.path)
    anim = gltf["animations"][report.animation]
    assert anim["name"] == "talk" and report.animation == 1
    by_node = {c["target"]["node"]: anim["samplers"][c["sampler"]] for c in anim["channels"]}
    assert sorted(by_node) == [0, 1, 2, 3]  # head, teeth and the two nodes instancing the eyes
    for node, sampler in by_node.items():
        mesh = gltf["meshes"][gltf["nodes"][node]["mesh"]]
        names = mesh["extras"]["targetNames"]
        times = accessor_array(gltf, binary, sampler["input"])
        out = accessor_array(gltf, binary, sampler["output"]).reshape(len(times), len(names))
        np.testing.assert_allclose(times, np.arange(len(w) + 1) / 30.0, atol=1e-6)
        np.testing.assert_array_equal(out[-1], out[-2])  # the last frame is held one frame period
        defaults = mesh.get("weights", [0.0] * len(names))
        for j, name in enumerate(names):
            expected = _expected(name, w) if match_target(name) else np.full(len(w), defaults[j])
            np.testing.assert_allclose(out[:-1, j], expected, atol=1e-7, err_msg=name)
    head = gltf["meshes"][0]["extras"]["targetNames"]
    # Maya-style names of the ICT halves: each half follows the bilateral ARKit weight
    j = head.index("blendShape1.browInnerUp_L")
    out = accessor_array(gltf, binary, by_node[0]["output"]).reshape(len(w) + 1, len(head))
    np.testing.assert_allclose(out[:-1, j], w[:, ARKIT_INDEX["browInnerUp"]], atol=1e-7)
    j = head.index("blendShape1.eyeBlink_L")
    np.testing.assert_allclose(out[:-1, j], w[:, ARKIT_INDEX["eyeBlinkLeft"]], atol=1e-7)
    assert len(rig.shape_names) == 53


def test_everything_else_is_untouched(character, tmp_path):
    path, _ = character
    before, bin_before = read_glb_chunks(path)
    report = retarget_glb(path, _weights(), 24.0, tmp_path / "animated.glb")
    after, bin_after = read_glb_chunks(report.path)
    for key in set(before) | set(after):
        if key not in NEW:
            assert after.get(key) == before.get(key), key
    for key in ("accessors", "bufferViews", "animations"):
        assert after[key][:len(before[key])] == before[key], key
    assert len(after["animations"]) == len(before["animations"]) + 1
    assert {k: v for k, v in after["buffers"][0].items() if k != "byteLength"} == \
        {k: v for k, v in before["buffers"][0].items() if k != "byteLength"}
    n = before["buffers"][0]["byteLength"]
    assert bin_after[:n] == bin_before[:n]  # existing binary data byte for byte
    assert after["buffers"][0]["byteLength"] > n


def test_validator_reports_nothing_new(character, tmp_path):
    path, _ = character
    out = retarget_glb(path, _weights(), 30.0, tmp_path / "animated.glb").path
    before, after = _validate(path), _validate(out)
    assert after["numErrors"] == 0 and after["numWarnings"] == 0, after["messages"]
    assert {m["code"] for m in after["messages"]} <= {m["code"] for m in before["messages"]}


def test_report_names_missing_shapes_and_undriven_targets(character, tmp_path):
    path, _ = character
    report = retarget_glb(path, _weights(), 30.0, tmp_path / "animated.glb")
    assert report.missing == ["tongueOut"]  # the rigs have no tongue shape
    assert report.undriven == [("head", "blendShape1.customSneer"), ("teeth", "bulge")]
    teeth = report.meshes[1]
    assert teeth.driven == {"JawOpen": ["jawOpen"], "Mouth_Close": ["mouthClose"]}
    assert report.meshes[2].nodes == [2, 3]
    assert report.duration == pytest.approx(45 / 30.0)
    assert "tongueOut" in report.summary() and "teeth/bulge" in report.summary()


@pytest.mark.parametrize("name, arkit", [
    ("eyeBlinkLeft", ["eyeBlinkLeft"]), ("EyeBlink_L", ["eyeBlinkLeft"]), ("blendShape1.eyeBlink_R", ["eyeBlinkRight"]),
    ("eyeBlink.L", ["eyeBlinkLeft"]), ("EYEBLINKLEFT", ["eyeBlinkLeft"]), ("Face:EyeLookIn_L", ["eyeLookInLeft"]),
    ("ARKit_jawOpen", ["jawOpen"]), ("mouthLeft", ["mouthLeft"]), ("MouthRight", ["mouthRight"]),
    ("jaw_Left", ["jawLeft"]), ("mouthFunnel", ["mouthFunnel"]), ("cheekPuff_R", ["cheekPuff"]),
    ("mouthSmile", ["mouthSmileLeft", "mouthSmileRight"]), ("mouthSmile_L", ["mouthSmileLeft"]),
    ("tongueOut", ["tongueOut"]), ("mouth", []), ("customSneer", []), ("Left", []),
])
def test_name_matching(name, arkit):
    assert [ARKIT_NAMES[i] for i in match_target(name)] == arkit


def test_every_arkit_name_matches_itself_and_its_pascal_case():
    for i, name in enumerate(ARKIT_NAMES):
        assert match_target(name) == (i,)
        assert match_target(name[0].upper() + name[1:]) == (i,)
    assert arkit_key("blendShape1.mouthLowerDown_L") == ("mouthlowerdown", "left")


def test_gltf_with_data_uri_is_retargeted(character, tmp_path):
    path, _ = character
    gltf, binary = read_glb_chunks(path)
    gltf["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    src = tmp_path / "avatar.gltf"
    src.write_text(json.dumps(gltf))
    report = retarget_glb(src, _weights(10), 30.0, tmp_path / "out.glb")
    after, bin_after = read_glb_chunks(report.path)
    assert "uri" not in after["buffers"][0]
    assert bin_after[:len(binary)] == binary[:gltf["buffers"][0]["byteLength"]]
    assert _validate(report.path)["numErrors"] == 0


def test_user_errors(character, tmp_path):
    path, _ = character
    with pytest.raises(InputError, match="shape"):
        retarget_glb(path, np.zeros((5, 51)), 30.0, tmp_path / "x.glb")
    with pytest.raises(InputError, match="NaN"):
        retarget_glb(path, np.full((5, 52), np.nan), 30.0, tmp_path / "x.glb")
    not_glb = tmp_path / "avatar.glb"
    not_glb.write_bytes(b"not a glb file at all")
    with pytest.raises(InputError, match="glTF 2.0 binary"):
        retarget_glb(not_glb, _weights(), 30.0, tmp_path / "x.glb")
    gltf, binary = read_glb_chunks(path)
    for mesh in gltf["meshes"]:
        mesh["extras"]["targetNames"] = [f"shape{j}" for j in range(len(mesh["extras"]["targetNames"]))]
    plain = tmp_path / "plain.gltf"
    gltf["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    plain.write_text(json.dumps(gltf))
    with pytest.raises(InputError, match="no morph targets named for ARKit"):
        retarget_glb(plain, _weights(), 30.0, tmp_path / "x.glb")
    assert not (tmp_path / "x.glb").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["avatar.glb", "plain.gltf"]


def test_cli_retarget_from_weights_file(character, tmp_path, capsys):
    path, _ = character
    w = _weights(20)
    write_arkit_json(tmp_path / "w.json", w, fps=60.0)
    out = tmp_path / "animated.glb"
    assert main(["retarget", "--character", str(path), "--weights", str(tmp_path / "w.json"),
                 "--out", str(out)]) == 0
    gltf, binary = read_glb_chunks(out)
    times = accessor_array(gltf, binary, gltf["animations"][-1]["samplers"][0]["input"])
    assert times[-1] == pytest.approx(20 / 60.0)
    assert "tongueOut" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(["retarget", "--character", str(tmp_path / "missing.glb"), "--weights", str(tmp_path / "w.json"),
              "--out", str(tmp_path / "y.glb")])
    assert exc.value.code == 2
    assert "facemotion: error:" in capsys.readouterr().err and not (tmp_path / "y.glb").exists()


def test_cli_retarget_from_labels(character, tmp_path, tmp_path_factory, capsys):
    """--sequence plays the generated sequence's ARKit weights; models that solve none give one clear error."""
    from _standins import cached_models
    from facemotion_runtime.api import FaceMotion

    models = cached_models(tmp_path_factory)
    path, _ = character
    out = tmp_path / "animated.glb"
    args = ["retarget", "--character", str(path), "--sequence", "neutral,high_smile,mouth_open,neutral",
            "--models", str(models), "--frames", "8", "--out", str(out)]
    seq = FaceMotion.load(models).generate(["neutral", "high_smile", "mouth_open", "neutral"], seed=0, frames=8)
    if getattr(seq, "blendshapes", None) is None:
        with pytest.raises(SystemExit) as exc:
            main(args)
        assert exc.value.code == 2 and "do not solve ARKit weights" in capsys.readouterr().err
        assert not out.exists()
    else:
        assert main(args) == 0
        gltf, binary = read_glb_chunks(out)
        sampler = gltf["animations"][-1]["samplers"][0]
        names = gltf["meshes"][0]["extras"]["targetNames"]
        played = accessor_array(gltf, binary, sampler["output"]).reshape(-1, len(names))
        j = names.index("blendShape1.jawOpen")
        np.testing.assert_allclose(played[:-1, j], seq.blendshapes[:, ARKIT_INDEX["jawOpen"]], atol=1e-6)


def test_undriven_targets_keep_node_or_mesh_default_weights(character, tmp_path):
    path, _ = character
    gltf, binary = read_glb_chunks(path)
    gltf["nodes"][1]["weights"] = [0.0, 0.0, 0.6]  # the teeth node overrides the mesh's 0.25 for "bulge"
    gltf["buffers"][0]["uri"] = "data:application/octet-stream;base64," + base64.b64encode(binary).decode()
    src = tmp_path / "avatar.gltf"
    src.write_text(json.dumps(gltf))
    w = _weights(6)
    report = retarget_glb(src, w, 30.0, tmp_path / "out.glb")
    out, bin_out = read_glb_chunks(report.path)
    anim = out["animations"][report.animation]
    sampler = next(anim["samplers"][c["sampler"]] for c in anim["channels"] if c["target"]["node"] == 1)
    teeth = accessor_array(out, bin_out, sampler["output"]).reshape(7, 3)
    np.testing.assert_allclose(teeth[:, 2], 0.6)
    np.testing.assert_allclose(teeth[:-1, 0], w[:, ARKIT_INDEX["jawOpen"]], atol=1e-7)


def test_api_retarget(character, tmp_path, tmp_path_factory):
    """FaceMotion.retarget plays the generated sequence's ARKit weights, or says the models solve none."""
    from _standins import cached_models
    from facemotion_runtime.api import FaceMotion
    from facemotion_runtime.errors import ModelError

    fm = FaceMotion.load(cached_models(tmp_path_factory))
    path, _ = character
    labels = ["neutral", "high_smile", "neutral"]
    seq = fm.generate(labels, seed=1, frames=6)
    if getattr(seq, "blendshapes", None) is None:
        with pytest.raises(ModelError, match="do not solve ARKit weights"):
            fm.retarget(path, labels, tmp_path / "a.glb", seed=1, frames=6)
        assert not (tmp_path / "a.glb").exists()
    else:
        report = fm.retarget(path, labels, tmp_path / "a.glb", seed=1, frames=6)
        assert report.frames == seq.num_frames and report.path.is_file()
