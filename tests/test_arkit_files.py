"""ARKit weight files: Live Link Face CSV layout and timecodes, JSON, the ARKit .glb, atomic streaming writers."""

from __future__ import annotations

import json
import os
from types import SimpleNamespace

import numpy as np
import pytest
from facemotion_runtime.arkit_files import (
    LLF_COLUMNS,
    ArkitCsvWriter,
    ArkitJsonWriter,
    llf_timecodes,
    read_arkit_csv,
    read_arkit_json,
    write_arkit_csv,
    write_arkit_json,
)
from facemotion_runtime.arkit_glb import ArkitGlbWriter, write_arkit_glb
from facemotion_runtime.arkit_names import ARKIT_NAMES
from facemotion_runtime.errors import InputError
from facemotion_runtime.glb_io import read_glb_chunks
from facemotion_runtime.morph_glb import read_morph_glb
from test_gltf import _face, _validate

# The header of a Live Link Face take, as listed by github.com/nmfisher/blender_livelinkface (bpylivelinkface.py)
LLF_HEADER = (
    "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,EyeLookInLeft,EyeLookOutLeft,EyeLookUpLeft,EyeSquintLeft,"
    "EyeWideLeft,EyeBlinkRight,EyeLookDownRight,EyeLookInRight,EyeLookOutRight,EyeLookUpRight,EyeSquintRight,"
    "EyeWideRight,JawForward,JawRight,JawLeft,JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,MouthLeft,"
    "MouthSmileLeft,MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,"
    "MouthStretchLeft,MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,MouthShrugUpper,"
    "MouthPressLeft,MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,MouthUpperUpLeft,MouthUpperUpRight,"
    "BrowDownLeft,BrowDownRight,BrowInnerUp,BrowOuterUpLeft,BrowOuterUpRight,CheekPuff,CheekSquintLeft,"
    "CheekSquintRight,NoseSneerLeft,NoseSneerRight,TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,"
    "LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll")


def _weights(t: int = 40, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0, 1, (t, 52)).astype(np.float32)


def test_csv_has_the_live_link_face_layout(tmp_path):
    w = _weights(3)
    w[:, ARKIT_NAMES.index("jawLeft")] = 0.25
    w[:, ARKIT_NAMES.index("mouthRight")] = 0.75
    lines = write_arkit_csv(tmp_path / "take.csv", w, fps=60).read_text().splitlines()
    assert lines[0] == LLF_HEADER and ",".join(LLF_COLUMNS) == LLF_HEADER
    row = lines[1].split(",")
    assert len(row) == 63 and row[0] == "00:00:00:00.000" and row[1] == "61"
    header = LLF_HEADER.split(",")
    assert float(row[header.index("JawLeft")]) == 0.25 and float(row[header.index("MouthRight")]) == 0.75
    assert float(row[header.index("JawRight")]) == pytest.approx(w[0, ARKIT_NAMES.index("jawRight")], abs=1e-8)
    assert row[header.index("HeadYaw"):] == ["0"] * 9


@pytest.mark.parametrize("fps, frame, code", [
    (30, 0, "00:00:00:00.000"), (30, 31, "00:00:01:01.000"), (60, 61, "00:00:01:01.000"),
    (60, 3600 * 60 + 59, "01:00:00:59.000"), (24, 1, "00:00:00:01.250"), (25, 24, "00:00:00:28.800"),
    (120, 3, "00:00:00:01.500"),
])
def test_timecodes(fps, frame, code):
    assert llf_timecodes(frame, 1, fps)[0] == code


def test_csv_round_trip_and_unreal_frame_rate_inference(tmp_path):
    for fps in (30.0, 60.0, 24.0):
        w = _weights(90)
        back, times = read_arkit_csv(write_arkit_csv(tmp_path / "t.csv", w, fps=fps))
        np.testing.assert_allclose(back, w, atol=1e-8)
        np.testing.assert_allclose(times, np.arange(90) / fps, atol=1e-6)


def test_json_round_trip_and_labels(tmp_path):
    w = _weights(7)
    labels = ["neutral"] * 3 + ["high_smile"] * 4
    path = write_arkit_json(tmp_path / "w.json", w, fps=25.0, labels=labels)
    doc = json.loads(path.read_text())
    assert doc["names"] == list(ARKIT_NAMES) and doc["fps"] == 25.0 and doc["labels"] == labels
    assert doc["num_frames"] == 7 and np.asarray(doc["weights"]).shape == (7, 52)
    back, fps = read_arkit_json(path)
    np.testing.assert_allclose(back, w, atol=1e-6) and fps == 25.0


@pytest.mark.parametrize("writer", [ArkitJsonWriter, ArkitCsvWriter])
def test_streaming_equals_whole_and_takes_sequence_chunks(tmp_path, writer):
    w = _weights(23)
    with writer(tmp_path / "whole", fps=30.0) as out:
        out.add(w)
    with writer(tmp_path / "chunks", fps=30.0) as out:
        for i in range(0, 23, 5):
            out.add(SimpleNamespace(blendshapes=w[i:i + 5], labels=[""] * len(w[i:i + 5])))
    assert (tmp_path / "whole").read_bytes() == (tmp_path / "chunks").read_bytes()


@pytest.mark.parametrize("writer", [ArkitJsonWriter, ArkitCsvWriter])
def test_failed_write_leaves_nothing(tmp_path, writer):
    with pytest.raises(InputError, match="NaN"), writer(tmp_path / "x.out") as out:
        out.add(_weights(4))
        out.add(np.full((2, 52), np.nan))
    with pytest.raises(InputError, match="shape"), writer(tmp_path / "y.out") as out:
        out.add(np.zeros((2, 51)))
    with pytest.raises(InputError, match="no frames"), writer(tmp_path / "z.out"):
        pass
    assert os.listdir(tmp_path) == []


def _face_shapes(seed: int = 0):
    verts, faces = _face(10)
    deltas = np.random.default_rng(seed).normal(size=(52,) + verts.shape) * 2.0
    return verts, faces, deltas


@pytest.mark.parametrize("quantize", [False, True])
def test_arkit_glb_plays_the_weights_and_validates(tmp_path, quantize):
    verts, faces, deltas = _face_shapes()
    w = _weights(30)
    path = write_arkit_glb(tmp_path / "a.glb", w, faces=faces, base=verts, deltas=deltas, fps=30.0,
                           quantize=quantize)
    issues = _validate(path)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]
    g = read_morph_glb(path)
    assert g.target_names == list(ARKIT_NAMES)
    expected = verts[None] + np.einsum("tk,knc->tnc", w, deltas)  # mm
    err = np.abs(g.frames() * 1e3 - np.concatenate([expected, expected[-1:]])).max()
    assert err < (0.05 if quantize else 1e-3)
    np.testing.assert_allclose(g.times, np.arange(31) / 30.0, atol=1e-6)  # lasts T / fps, holds the last frame
    n = len(verts)  # size: 52 x N targets + (T + 1) x 52 weights + the base mesh, not T x N
    _, binary = read_glb_chunks(path)
    mesh = n * (8 if quantize else 12) + n * 12 + len(faces) * 6
    assert len(binary) <= 52 * n * (8 if quantize else 12) + 31 * 52 * 4 + 31 * 4 + mesh + 4 * 60


def test_arkit_glb_writer_checks_its_input(tmp_path):
    verts, faces, deltas = _face_shapes()
    with pytest.raises(InputError, match="deltas"):
        ArkitGlbWriter(tmp_path / "a.glb", faces, base=verts, deltas=deltas[:51])
    with pytest.raises(InputError, match="NaN"), ArkitGlbWriter(tmp_path / "a.glb", faces, base=verts,
                                                                 deltas=deltas) as out:
        out.add(_weights(3))
        out.add(np.full((1, 52), np.inf))
    assert os.listdir(tmp_path) == []
