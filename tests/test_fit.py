"""Fitting a mesh of another topology (facemotion_runtime.fit*) and animating it through the fit (fitted.py).

Most tests use the procedural bundle in models/ (its face, subdivided, rotated and in cm, is the "user
mesh": its first vertices are the bundled face's, so the truth is known); the accuracy test on ICT
identities skips without ../shared.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import trimesh
from facemotion_runtime.api import FaceMotion
from facemotion_runtime.cli import main
from facemotion_runtime.errors import FaceMotionError, FitError, InputError, MeshError, TopologyError
from facemotion_runtime.fit import FitWarning
from facemotion_runtime.fit_align import check_landmarks, read_landmarks, umeyama
from facemotion_runtime.fit_surface import Surface
from facemotion_runtime.fitted import FittedFace
from facemotion_runtime.mesh_io import Mesh, write_mesh
from facemotion_runtime.sequence import Sequence

LABELS = ["neutral", "mouth_open", "high_smile"]


def _rotation(seed: int) -> np.ndarray:
    return trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))[:3, :3]


@pytest.fixture(scope="module")
def fm() -> FaceMotion:
    return FaceMotion.load()


@pytest.fixture(scope="module")
def user(fm):
    """The bundled face subdivided (its vertices first), rotated, moved, in cm: (Mesh, rotation, shift)."""
    v, f = trimesh.remesh.subdivide(fm.face.vertices, fm.face.faces)
    rot, shift = _rotation(3), np.array([40.0, -20.0, 75.0])
    return Mesh((np.asarray(v) @ rot.T + shift) / 10.0, np.asarray(f)), rot, shift


@pytest.fixture(scope="module")
def fitted(fm, user) -> FittedFace:
    mesh, _, _ = user
    return fm.fit(mesh, fm.landmark_indices, units="cm")  # subdivision keeps the face's vertex ids


# ----------------------------------------------------------------------------------------- pieces
def test_umeyama_recovers_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(68, 3)) * 50
    rot = _rotation(1)
    sim = umeyama(src, 1.7 * src @ rot.T + [3.0, -4.0, 5.0])
    assert sim.scale == pytest.approx(1.7, rel=1e-9)
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-9)
    np.testing.assert_allclose(sim.translation, [3.0, -4.0, 5.0], atol=1e-8)


def test_landmark_files_indices_and_points(tmp_path):
    idx = np.arange(68) * 3
    (tmp_path / "a.json").write_text(json.dumps({"landmarks": idx.tolist()}))
    np.save(tmp_path / "b.npy", idx.astype(float).reshape(68, 1))
    pts = np.random.default_rng(0).normal(size=(68, 3))
    np.savetxt(tmp_path / "c.txt", pts)
    assert np.array_equal(read_landmarks(tmp_path / "a.json", 300), idx)
    assert read_landmarks(tmp_path / "b.npy", 300).dtype.kind == "i"
    np.testing.assert_allclose(read_landmarks(tmp_path / "c.txt", 300), pts)


@pytest.mark.parametrize("values, words", [
    (np.arange(67), "need 68"), (np.arange(68) + 250, "outside the mesh's 300"),
    (np.r_[np.arange(67), 0], "repeat"), (np.full((68, 3), np.nan), "NaN"), (np.arange(68) + 0.5, "whole"),
    (np.zeros((68, 2)), r"got shape \(68, 2\)"), (-np.arange(1, 69), "outside the mesh's 300"),
    (np.array(["a"] * 68), "must be numbers"),
])
def test_bad_landmarks_are_refused(values, words):
    with pytest.raises(InputError, match=words):
        check_landmarks(values, 300)


def test_closest_points_fast_agrees_with_exact(fm):
    rng = np.random.default_rng(0)
    s = Surface(fm.face.vertices, fm.face.faces)
    q = fm.face.vertices + rng.normal(0, 1.0, fm.face.vertices.shape)
    fast, exact = s.nearest_fast(q), s.nearest(q)
    assert np.mean(fast.distances <= exact.distances + 1e-9) > 0.99
    np.testing.assert_allclose(np.einsum("ij,ijk->ik", exact.barycentric, s.vertices[s.faces[exact.triangles]]),
                               exact.points, atol=1e-9)


def _toy_fitted(rotation: np.ndarray | None = None) -> FittedFace:
    rotation = np.eye(3) if rotation is None else rotation
    rng = np.random.default_rng(0)
    template = rng.normal(size=(10, 3))
    corners = rng.integers(0, 10, (6, 3))
    w = rng.random((6, 3))
    w /= w.sum(1, keepdims=True)
    offsets = rng.normal(0, 0.1, (6, 3))
    v = np.einsum("ij,ijk->ik", w, template[corners]) + offsets
    return FittedFace(v @ rotation.T + 1.0, np.array([[0, 1, 2]]), template, "hash", corners, w, offsets,
                      np.zeros(68, int), rotation=rotation, translation=np.ones(3))


def test_map_is_one_gather_and_blend_back_in_the_user_frame(tmp_path):
    ff = _toy_fitted(_rotation(2))
    np.testing.assert_allclose(ff.map(ff.template), ff.vertices, atol=1e-12)
    frames = ff.template[None] + np.random.default_rng(1).normal(size=(4, 10, 3))
    expect = (np.einsum("ij,tijk->tik", ff.weights, frames[:, ff.corners]) + ff.offsets) @ ff.rotation.T + 1.0
    np.testing.assert_allclose(ff.map(frames), expect, atol=1e-12)
    back = FittedFace.load(ff.save(tmp_path / "x.fit.npz"))
    np.testing.assert_allclose(back.map(frames), expect, atol=1e-5)


def test_fit_files_errors(tmp_path, fm):
    np.savez(tmp_path / "other.npz", vertices=np.zeros((3, 3)))
    with pytest.raises(FaceMotionError, match="not a fitted face"):
        FittedFace.load(tmp_path / "other.npz")
    with pytest.raises(FaceMotionError, match="does not exist"):
        FittedFace.load(tmp_path / "none.fit.npz")
    with pytest.raises(TopologyError, match="another bundled face"):
        fm.neutral(_toy_fitted())


# ------------------------------------------------------------------------------------- whole fits
def test_fit_recovers_the_template_and_the_pose(fitted, user, fm):
    _, rot, shift = user
    np.testing.assert_allclose(fitted.rotation, rot, atol=1e-6)
    np.testing.assert_allclose(fitted.translation, shift, atol=1e-4)
    assert np.abs(fitted.template - fm.face.vertices).max() < 0.01  # mm: the user mesh is the face itself
    assert fitted.report["mesh_to_template_mm"]["p95"] < 0.01
    assert fitted.num_vertices == 4 * len(fm.face.vertices) - 3 * len(fm.face.vertices) + len(
        trimesh.Trimesh(fm.face.vertices, fm.face.faces, process=False).edges_unique)


def test_generate_on_a_fitted_face_is_the_template_animation_in_the_user_topology(fitted, user, fm):
    _, rot, shift = user
    ours = fm.generate(LABELS, mesh=fitted, seed=0, frames=8)
    ref = fm.generate(LABELS, seed=0, frames=8)
    assert ours.vertices.shape == (ref.num_frames, fitted.num_vertices, 3)
    assert np.array_equal(ours.faces, fitted.faces)
    n = len(fm.face.vertices)
    err = np.linalg.norm(ours.vertices[:, :n] - (ref.vertices.astype(np.float64) @ rot.T + shift), axis=-1)
    # closed lips: coincident vertices of two sheets; each must follow its own (the facing tie-break)
    assert np.percentile(err, 99.9) < 0.01 and err.mean() < 0.005


def test_every_entry_point_takes_a_fitted_face(fitted, fm, tmp_path):
    path = fitted.save(tmp_path / "head.fit.npz")
    m = fitted.num_vertices
    out = fm.generate_to(tmp_path / "a.npz", LABELS, mesh=path, seed=0, frames=5)
    assert Sequence.load(out).vertices.shape[1] == m
    glb = fm.generate_to(tmp_path / "a.glb", LABELS, mesh=path, seed=0, frames=5)
    loaded = trimesh.load(glb, process=False, force="mesh")
    assert len(loaded.vertices) == m
    seq = fm.generate(LABELS, mesh=fitted, seed=0, frames=5)
    tr = fm.transfer(seq.vertices[:, fm.landmark_indices] * 0 + fm.face.vertices[fm.landmark_indices], mesh=path)
    assert tr.vertices.shape[1] == m
    inter = fm.interpolate(("neutral", "mouth_open"), ("neutral", "high_smile"), steps=2, mesh=fitted, frames=4)
    assert all(s.vertices.shape[1] == m for s in inter)


def test_cli_fit_then_generate(tmp_path, fm, capsys):
    v, f = trimesh.remesh.subdivide(fm.face.vertices, fm.face.faces)
    write_mesh(tmp_path / "head.obj", np.asarray(v) @ _rotation(5).T, f)
    (tmp_path / "lm.json").write_text(json.dumps(fm.landmark_indices.tolist()))
    assert main(["fit", "--mesh", str(tmp_path / "head.obj"), "--landmarks", str(tmp_path / "lm.json"),
                 "--out", str(tmp_path / "head.fit.npz")]) == 0
    assert main(["generate", "--sequence", ",".join(LABELS), "--mesh", str(tmp_path / "head.fit.npz"),
                 "--frames", "4", "--out", str(tmp_path / "out.npz")]) == 0
    assert Sequence.load(tmp_path / "out.npz").vertices.shape[1] == len(v)
    (tmp_path / "bad.json").write_text(json.dumps(list(range(60))))
    with pytest.raises(SystemExit) as e:
        main(["fit", "--mesh", str(tmp_path / "head.obj"), "--landmarks", str(tmp_path / "bad.json"),
              "--out", str(tmp_path / "x.fit.npz")])
    assert e.value.code == 2 and "need 68" in capsys.readouterr().err
    assert not (tmp_path / "x.fit.npz").exists()


def test_automatic_alignment_finds_the_pose(fm, user):
    mesh, rot, shift = user
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitWarning)  # a sure alignment warns about nothing
        ff = fm.fit(mesh, units="cm")
    angle = np.degrees(np.arccos(np.clip((np.trace(ff.rotation @ rot.T) - 1) / 2, -1, 1)))
    assert angle < 3.0 and not ff.report["unsure"]
    assert ff.report["mesh_to_template_mm"]["mean"] < 0.5


def test_not_a_face_is_refused(fm):
    ball = trimesh.creation.icosphere(4, radius=100.0)
    sphere = Mesh(np.asarray(ball.vertices), np.asarray(ball.faces))
    with pytest.raises(FitError, match="does not look like a face"):
        fm.fit(sphere)
    with pytest.raises(FitError, match="landmarks do not match"):
        fm.fit(sphere, np.random.default_rng(0).choice(len(ball.vertices), 68, replace=False))


def test_non_manifold_is_refused_and_disconnected_is_said(fm, fitted):
    f = fm.face
    doubled = Mesh(f.vertices, np.concatenate([f.faces, f.faces, f.faces[:, ::-1]]))
    with pytest.raises(FitError, match="not a surface"):
        fm.fit(doubled, fm.landmark_indices)
    box = trimesh.creation.box((5, 5, 5))
    v = np.concatenate([f.vertices, np.asarray(box.vertices) + [0.0, 0.0, 150.0]])
    faces = np.concatenate([f.faces, np.asarray(box.faces) + len(f.vertices), f.faces[:3]])  # 3 triangles twice
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ff = fm.fit(Mesh(v, faces), fm.landmark_indices)
    said = [str(w.message) for w in caught if issubclass(w.category, FitWarning)]
    assert any("2 disconnected pieces: registered on the largest" in m for m in said), said
    assert any("non-manifold edges kept" in m for m in said), said
    assert ff.num_vertices == len(v) and ff.report["notes"] == said


def test_bad_landmark_files_are_refused(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_landmarks(tmp_path / "none.json", 300)
    (tmp_path / "d.json").write_text(json.dumps({"marks": list(range(68))}))
    with pytest.raises(InputError, match="needs a 'landmarks'"):
        read_landmarks(tmp_path / "d.json", 300)
    (tmp_path / "t.txt").write_text("1 2 x\n")
    with pytest.raises(InputError, match="could not be read as landmarks"):
        read_landmarks(tmp_path / "t.txt", 300)


def test_unusable_meshes_are_refused_before_any_work(fm):
    f = fm.face
    with pytest.raises(FitError, match="only 4 vertices"):
        fm.fit(Mesh(np.eye(4, 3), np.array([[0, 1, 2], [0, 2, 3]])))
    bad = f.vertices.copy()
    bad[5] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        fm.fit(Mesh(bad, f.faces))
    with pytest.raises(FitError, match="triangles into its"):
        fm.fit(Mesh(f.vertices, f.faces + len(f.vertices)))


def test_cli_refuses_a_mesh_that_is_not_a_face_in_one_line(tmp_path, capsys):
    ball = trimesh.creation.icosphere(4, radius=100.0)
    write_mesh(tmp_path / "ball.obj", np.asarray(ball.vertices), np.asarray(ball.faces))
    with pytest.raises(SystemExit) as e:
        main(["fit", "--mesh", str(tmp_path / "ball.obj"), "--out", str(tmp_path / "ball.fit.npz")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "does not look like a face" in err and "--landmarks" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "ball.fit.npz").exists()


def test_an_unsure_automatic_alignment_says_how_to_give_landmarks(fm, monkeypatch):
    import facemotion_runtime.fit_align as fit_align

    monkeypatch.setattr(fit_align, "UNSURE_RESIDUAL", 0.0)  # every residual is "loose" now
    face = fm.face
    with pytest.warns(FitWarning, match=r"automatic alignment is unsure: this head.s shape differs.*--landmarks FILE"):
        ff = fm.fit(Mesh(face.vertices @ _rotation(6).T, face.faces))
    assert ff.report["unsure"] and ff.report["alignment"] == "automatic"
