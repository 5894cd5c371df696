"""FaceMotion API on stand-in ONNX models: generate, chunks/streaming, interpolate, transfer, errors, threads."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import onnxruntime as ort
import pytest
from _standins import LABELS, prototypes
from facemotion_runtime import FaceMotion, Sequence
from facemotion_runtime.errors import InputError, LabelError, MeshError, OutputError, TopologyError
from facemotion_runtime.mesh_io import Mesh, write_mesh
from facemotion_runtime.motion import landmark_track
from facemotion_runtime.normalise import normalise
from facemotion_runtime.sphere import normalise_point
from facemotion_runtime.srvf import resample_srvf, to_unit


def _rotation(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def test_generate_matches_independent_pipeline(fm, models):
    labels = ["bareteeth", "eyebrow", "neutral"]
    seq = fm.generate(labels, seed=4, frames=12)
    assert seq.vertices.shape == (2 * 11 + 1, 162, 3) and seq.units == "mm"
    # the same pipeline by hand, straight on onnxruntime
    gen = ort.InferenceSession(str(models / "generator.onnx"), providers=["CPUExecutionProvider"])
    dec = ort.InferenceSession(str(models / "decoder.onnx"), providers=["CPUExecutionProvider"])
    z = np.random.default_rng(4).standard_normal((2, 128)).astype(np.float32)
    q, amp = gen.run(None, {"z": z, "start": np.array([1, 3]), "end": np.array([3, 0])})
    face = fm.face.vertices
    lm = face[fm.landmark_indices]
    start = lm + prototypes()[1] * normalise(lm).scale
    parts = [start[None]]
    for i in range(2):
        unit, a = to_unit(resample_srvf(normalise_point(q[i]) * np.sqrt(amp[i]), 11))
        track = landmark_track((unit, a), start, reference=lm)
        if i == 1:  # ends in "neutral": the offset of the end is spread linearly over the transition
            track = track + np.linspace(0, 1, 12)[:, None, None] * (lm - track[-1])
        parts.append(track[1:])
        start = track[-1]
    track = np.concatenate(parts)
    d = dec.run(None, {"landmark_displacement": (track - lm).astype(np.float32)})[0]
    np.testing.assert_allclose(seq.vertices, face + d, atol=1e-3)
    np.testing.assert_allclose(fm.landmark_track(labels, seed=4, frames=12)[0], track, atol=1e-4)


def test_transitions_to_neutral_end_on_the_neutral(models):
    labels = ["neutral", "mouth_open", "bareteeth", "neutral"]
    anchored = FaceMotion.load(models, threads=1)
    free = FaceMotion.load(models, threads=1)
    free.anchor_neutral = False
    lm = anchored.face.vertices[anchored.landmark_indices]
    a, _ = anchored.landmark_track(labels, seed=3, frames=20)
    b, _ = free.landmark_track(labels, seed=3, frames=20)
    np.testing.assert_allclose(a[-1], lm, atol=1e-9)
    assert np.abs(b[-1] - lm).max() > 1e-3  # the generated end alone drifts off the neutral
    np.testing.assert_allclose(a[:39], b[:39])  # only the transition into neutral is touched


def test_frames_labels_and_seed(fm):
    seq = fm.generate(["neutral", "bareteeth", "eyebrow"], seed=0)
    assert seq.num_frames == 59 and seq.fps == 30.0
    assert seq.labels[0] == "neutral" and seq.labels[-1] == "eyebrow" and "bareteeth" in seq.labels
    again = fm.generate(["neutral", "bareteeth", "eyebrow"], seed=0)
    other = fm.generate(["neutral", "bareteeth", "eyebrow"], seed=1)
    assert np.array_equal(seq.vertices, again.vertices)
    assert np.abs(seq.vertices - other.vertices).max() > 1e-3
    track, _ = fm.landmark_track(["neutral", "bareteeth"], seed=0)
    np.testing.assert_allclose(track[0], fm.face.vertices[fm.landmark_indices], atol=1e-9)


def test_frames_resample_keeps_the_path_end(fm):
    t30, _ = fm.landmark_track(["neutral", "mouth_open"], seed=2, frames=30)
    t45, _ = fm.landmark_track(["neutral", "mouth_open"], seed=2, frames=45)
    assert len(t45) == 45
    np.testing.assert_allclose(t45[-1], t30[-1], atol=1e-6)
    np.testing.assert_allclose(t45[0], t30[0], atol=1e-9)
    s = fm.generate(["neutral", "mouth_open"], frames=45, fps=24)
    assert s.num_frames == 45 and s.fps == 24


def test_mesh_input_units_and_topology(fm, tmp_path):
    face = fm.face
    shifted = face.vertices + np.array([1.0, 2.0, 3.0])
    path = write_mesh(tmp_path / "n.obj", shifted / 10.0, face.faces)  # in cm
    seq = fm.generate(["neutral", "lips_up"], mesh=path, units="cm", seed=0, frames=5)
    ref = fm.generate(["neutral", "lips_up"], mesh=Mesh(shifted, face.faces), seed=0, frames=5)
    np.testing.assert_allclose(seq.vertices, ref.vertices, atol=1e-3)
    with pytest.raises(TopologyError, match="162"):
        fm.generate(["neutral", "lips_up"], mesh=Mesh(face.vertices[:100], face.faces[:50]))
    with pytest.raises(TopologyError, match="different faces"):
        fm.generate(["neutral", "lips_up"], mesh=Mesh(face.vertices, face.faces[:, ::-1]))
    bad = face.vertices.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):  # the class a NaN in a mesh file gets (issue 10 item 6)
        fm.generate(["neutral", "lips_up"], mesh=Mesh(bad, face.faces))
    bad_file = tmp_path / "bad.obj"
    bad_file.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in bad) +
                        "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in face.faces))
    with pytest.raises(MeshError, match="NaN"):
        fm.generate(["neutral", "lips_up"], mesh=bad_file)
    with pytest.raises(MeshError):
        fm.generate(["neutral", "lips_up"], mesh=tmp_path / "missing.obj")
    with pytest.raises(InputError, match="units"):
        fm.generate(["neutral", "lips_up"], units="inch")


def test_label_errors(fm):
    with pytest.raises(LabelError, match="unknown label 'smirk'; valid labels: neutral, bareteeth"):
        fm.generate(["neutral", "smirk"])
    with pytest.raises(InputError, match="at least two labels"):
        fm.generate(["neutral"])
    with pytest.raises(InputError, match=">= 2"):
        fm.generate(["neutral", "eyebrow"], frames=1)


def test_chunks_and_streamed_outputs(fm, tmp_path):
    labels = ["neutral", "bareteeth", "eyebrow", "cheeks_in", "neutral"]
    full = fm.generate(labels, seed=3, frames=20)
    chunks = list(fm.generate_chunks(labels, seed=3, frames=20, chunk=16))
    assert [c.num_frames for c in chunks] == [16] * 4 + [full.num_frames - 64]
    np.testing.assert_array_equal(np.concatenate([c.vertices for c in chunks]), full.vertices)
    path = fm.generate_to(tmp_path / "s.npz", labels, seed=3, frames=20, chunk=16)
    back = Sequence.load(path)
    np.testing.assert_array_equal(back.vertices, full.vertices)
    assert back.labels == full.labels and back.fps == full.fps
    folder = fm.generate_to(tmp_path / "frames", labels[:2], seed=3, frames=7, format="ply")
    assert sorted(p.name for p in folder.iterdir()) == [".facemotion-frames.json"] + [
        f"frame_{t:05d}.ply" for t in range(7)]
    with pytest.raises(OutputError, match="unknown output format"):
        fm.generate_to(tmp_path / "x.mp4", labels[:2])
    assert not (tmp_path / "x.mp4").exists()


def test_generate_to_glb(fm, tmp_path):
    from facemotion_runtime.gltf_read import read_glb

    seq = fm.generate(["neutral", "high_smile"], seed=5, frames=9)
    path = fm.generate_to(tmp_path / "a.glb", ["neutral", "high_smile"], seed=5, frames=9, chunk=4)
    err = np.linalg.norm(read_glb(path).frames() * 1000.0 - seq.vertices, axis=-1)
    assert err.max() <= 0.05  # the compact basis .glb: every vertex within 0.05 mm
    path = fm.generate_to(tmp_path / "f.glb", ["neutral", "high_smile"], seed=5, frames=9, chunk=4,
                          format="glb-frames")
    np.testing.assert_allclose(read_glb(path).frames() * 1000.0, seq.vertices, atol=1e-3)


def test_interpolate_endpoints_are_the_two_transitions(fm):
    mix = fm.interpolate(("neutral", "cheeks_in"), ("neutral", "mouth_open"), steps=5, seed=1, frames=10)
    assert len(mix) == 5 and all(s.num_frames == 10 for s in mix)
    a = fm.generate(["neutral", "cheeks_in"], seed=1, frames=10)
    b = fm.generate(["neutral", "mouth_open"], seed=1, frames=10)
    np.testing.assert_allclose(mix[0].vertices, a.vertices, atol=1e-3)
    np.testing.assert_allclose(mix[-1].vertices, b.vertices, atol=1e-3)
    mid = np.abs(mix[2].vertices - a.vertices).max()
    assert 0 < mid < np.abs(b.vertices - a.vertices).max()


def test_transfer_recovers_a_moved_and_scaled_copy(fm):
    track, _ = fm.landmark_track(["neutral", "bareteeth", "eyebrow"], seed=0, frames=10)
    lm = fm.face.vertices[fm.landmark_indices]
    np.testing.assert_allclose(fm.transfer_track(track, lm), track, atol=1e-8)
    moved = (track * 1.3) @ _rotation(25).T + np.array([10.0, -4.0, 2.0])
    np.testing.assert_allclose(fm.transfer_track(moved, lm), track, atol=1e-6)
    # with an explicit neutral the first frame's offset is kept (scaled into the target)
    off = fm.transfer_track(moved[3:], lm, source_neutral=moved[0])
    np.testing.assert_allclose(off, track[3:], atol=1e-6)
    seq = fm.transfer(moved / 1000.0, source_units="m")
    assert seq.num_frames == len(track) and set(seq.labels) == {"transfer"}


def test_transfer_input_errors(fm):
    with pytest.raises(InputError, match="NaN"):
        fm.transfer(np.full((4, 68, 3), np.nan))
    with pytest.raises(InputError, match="shape"):
        fm.transfer(np.zeros((4, 60, 3)))


def test_generate_is_thread_safe(models):
    fm = FaceMotion.load(models, threads=1)  # fresh: sessions are created under concurrent first use
    jobs = [(["neutral", LABELS[1 + i % 12], LABELS[(5 * i) % 13]], i) for i in range(8)]
    with ThreadPoolExecutor(4) as pool:
        parallel = list(pool.map(lambda j: fm.generate(j[0], seed=j[1], frames=8).vertices, jobs))
    sequential = [fm.generate(lab, seed=s, frames=8).vertices for lab, s in jobs]
    for p, s in zip(parallel, sequential):
        np.testing.assert_array_equal(p, s)
