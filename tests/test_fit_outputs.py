"""Every output of a fitted face is in the user's own topology: its vertices, faces and UVs; ARKit outputs
carry the bundle's 52 shapes through the correspondence (FittedFace.map_shapes).

The user mesh is the bundled face subdivided and rotated, written as an OBJ with texture coordinates
(``vt``), fitted once for the module.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from facemotion_runtime.api import FaceMotion
from facemotion_runtime.arkit_names import ARKIT_NAMES
from facemotion_runtime.fit import load_user_mesh
from facemotion_runtime.fitted import FittedFace
from facemotion_runtime.glb_io import accessor_array, read_glb_chunks
from facemotion_runtime.mesh_io import read_mesh, write_mesh
from facemotion_runtime.morph_glb import read_morph_glb
from facemotion_runtime.sequence import Sequence

LABELS = ["neutral", "mouth_open", "high_smile"]


def _rotation(seed: int) -> np.ndarray:
    return trimesh.transformations.random_rotation_matrix(np.random.default_rng(seed).random(3))[:3, :3]


@pytest.fixture(scope="module")
def fm() -> FaceMotion:
    return FaceMotion.load(threads=1)


@pytest.fixture(scope="module")
def head(fm, tmp_path_factory):
    """(path of an OBJ with UVs, its UVs): the bundled face subdivided (its vertex ids first) and rotated."""
    v, f = trimesh.remesh.subdivide(fm.face.vertices, fm.face.faces)
    v = np.asarray(v) @ _rotation(7).T + [10.0, 20.0, -30.0]
    uv = (v[:, :2] - v[:, :2].min(0)) / np.ptp(v[:, :2], axis=0)  # a planar projection in [0, 1]
    path = write_mesh(tmp_path_factory.mktemp("head") / "head.obj", v, f, uv)
    return path, uv


@pytest.fixture(scope="module")
def fitted(fm, head) -> FittedFace:
    return fm.fit(head[0], fm.landmark_indices)


def _texcoords(path) -> np.ndarray:
    gltf, binary = read_glb_chunks(path)
    attrs = gltf["meshes"][0]["primitives"][0]["attributes"]
    assert "TEXCOORD_0" in attrs, sorted(attrs)
    t = accessor_array(gltf, binary, attrs["TEXCOORD_0"])
    return np.stack([t[:, 0], 1.0 - t[:, 1]], axis=1)  # glTF's v points down


def test_the_obj_uvs_survive_reading_and_the_fit(head, fitted):
    path, uv = head
    obj = path.read_text()
    assert "vt " in obj and "mtllib" not in obj  # no reference to a material file that is not written
    np.testing.assert_allclose(load_user_mesh(path).uv, uv, atol=1e-6)
    np.testing.assert_allclose(fitted.uv, uv, atol=1e-6)


def test_map_shapes_is_the_map_of_the_displaced_template():
    rng = np.random.default_rng(0)
    template, rot = rng.normal(size=(10, 3)), _rotation(4)
    corners, w = rng.integers(0, 10, (6, 3)), rng.random((6, 3))
    w /= w.sum(1, keepdims=True)
    ff = FittedFace(np.zeros((6, 3)), np.array([[0, 1, 2]]), template, "h", corners, w, rng.normal(size=(6, 3)),
                    np.zeros(68, int), rotation=rot, translation=[1.0, 2.0, 3.0])
    deltas = rng.normal(size=(5, 10, 3))
    np.testing.assert_allclose(ff.map_shapes(deltas), ff.map(template + deltas) - ff.map(template), atol=1e-12)


@pytest.mark.parametrize("name, fmt", [("frames_obj", "obj"), ("frames_ply", "ply"), ("a.npz", None),
                                       ("a.glb", None), ("b.glb", "glb-frames"), ("c.glb", "arkit-glb")])
def test_every_format_writes_the_users_topology_and_uvs(fm, fitted, head, tmp_path, name, fmt):
    _, uv = head
    out = fm.generate_to(tmp_path / name, LABELS, mesh=fitted, seed=0, frames=4, format=fmt)
    m = fitted.num_vertices
    if fmt in ("obj", "ply"):
        frame = out / f"frame_00003.{fmt}"
        assert np.array_equal(read_mesh(frame).faces, fitted.faces)
        loaded = trimesh.load(frame, process=False, maintain_order=True)
        np.testing.assert_allclose(loaded.visual.uv, uv, atol=1e-5)
        assert len(loaded.vertices) == m
    elif name.endswith(".npz"):
        with np.load(out) as z:
            np.testing.assert_allclose(z["uv"], uv, atol=1e-6)
        seq = Sequence.load(out)
        assert seq.vertices.shape[1] == m and np.array_equal(seq.faces, fitted.faces)
        np.testing.assert_allclose(seq.uv, uv, atol=1e-6)
    else:
        np.testing.assert_allclose(_texcoords(out), uv, atol=1e-6)
        g = read_morph_glb(out) if fmt != "glb-frames" else None
        if g is not None:
            assert g.base.shape == (m, 3) and np.array_equal(g.faces, fitted.faces)


def test_the_arkit_glb_carries_the_52_shapes_through_the_correspondence(fm, fitted, tmp_path):
    rig = fm.bundle.arkit_rig()
    if rig is None:
        pytest.skip("these models have no ARKit rig")
    out = fm.generate_to(tmp_path / "arkit.glb", LABELS, mesh=fitted, seed=0, frames=4, format="arkit-glb")
    g = read_morph_glb(out)
    assert g.target_names == list(ARKIT_NAMES) and np.array_equal(g.faces, fitted.faces)
    seq = fm.generate(LABELS, mesh=fitted, seed=0, frames=4)
    # what the file plays: the user's neutral + the solved weights x the shapes mapped to the user's vertices
    expect = fitted.vertices + np.einsum("tk,kmc->tmc", seq.blendshapes, fitted.map_shapes(rig.deltas))
    played = g.frames(0, seq.num_frames) * 1e3  # metres -> mm
    assert np.abs(played - expect).max() < 0.05  # mm: int16 quantization of a ~0.3 m head
    assert np.abs(expect - fitted.vertices).max() > 1.0  # the shapes move the face: the check can fail
    for suffix in (".json", ".csv"):  # the weight outputs take a fitted face as well
        w = fm.generate_to(tmp_path / f"w{suffix}", LABELS, mesh=fitted, seed=0, frames=4)
        assert w.stat().st_size > 0
    weights = json.loads((tmp_path / "w.json").read_text())
    assert json.dumps(weights).count("jawOpen") >= 1


def test_transfer_interpolate_and_previews_take_a_fitted_face(fm, fitted, head, tmp_path):
    pytest.importorskip("matplotlib")
    _, uv = head
    m = fitted.num_vertices
    seq = fm.generate(LABELS, seed=0, frames=4)
    tr = fm.transfer(seq.landmarks, mesh=fitted)
    assert tr.vertices.shape == (seq.num_frames, m, 3) and np.array_equal(tr.faces, fitted.faces)
    np.testing.assert_allclose(tr.uv, uv, atol=1e-6)
    out = fm.transfer_to(tmp_path / "t.glb", seq.landmarks, mesh=fitted, also=[tmp_path / "t.gif"])
    np.testing.assert_allclose(_texcoords(out), uv, atol=1e-6)
    assert (tmp_path / "t.gif").stat().st_size > 0
    inter = fm.interpolate(("neutral", "mouth_open"), ("neutral", "high_smile"), steps=2, mesh=fitted, frames=4)
    assert all(s.vertices.shape[1] == m and s.uv is not None for s in inter)
    sheet = inter[1].save(tmp_path / "sheet.png")
    assert sheet.stat().st_size > 0
    inter[1].save(tmp_path / "inter_frames", format="obj")
    loaded = trimesh.load(tmp_path / "inter_frames" / "frame_00000.obj", process=False, maintain_order=True)
    np.testing.assert_allclose(loaded.visual.uv, uv, atol=1e-5)
