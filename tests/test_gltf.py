"""Binary glTF output: the Khronos validator finds no errors, and the file reads back to the sequence.

The validator is the npm package ``gltf-validator`` (install: ``npm install gltf-validator`` in a
folder named by ``$GLTF_VALIDATOR_DIR``, or in the repository's or its parent's ``tools/`` or root;
``.ci/run`` installs it in ``.ci/tools``). Only the ``*_validates`` / ``*_validator`` tests need it and
are skipped, with the reason, when node or the package is absent; the read-back checks are separate
tests and always run.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from facemotion_runtime import Sequence
from facemotion_runtime.errors import InputError, OutputError
from facemotion_runtime.gltf import GlbWriter, write_glb
from facemotion_runtime.gltf_read import read_glb

ROOT = Path(__file__).resolve().parents[1]
VALIDATE_JS = """
const fs = require('fs');
const validator = require(process.argv[1]);
validator.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 50})
  .then((r) => { console.log(JSON.stringify(r.issues)); })
  .catch((e) => { console.error(String(e)); process.exit(2); });
"""


def _validator_dir() -> Path | None:
    candidates = [os.environ.get("GLTF_VALIDATOR_DIR")] + [
        str(p) for p in (ROOT / ".ci" / "tools", ROOT, ROOT / "tools", ROOT.parent / "tools", ROOT.parent)]
    for c in candidates:
        if not c:
            continue
        p = Path(c)
        for d in (p / "node_modules" / "gltf-validator", p / "gltf-validator", p):
            if (d / "package.json").is_file() and d.name == "gltf-validator":
                return d
    return None


def _validate(path: Path) -> dict:
    node = shutil.which("node")
    vdir = _validator_dir()
    if node is None:
        pytest.skip("node is not installed; install Node.js and `npm install gltf-validator` to validate glTF")
    if vdir is None:
        pytest.skip("npm package gltf-validator not found; run `npm install gltf-validator` in "
                    "$GLTF_VALIDATOR_DIR (or ../tools) to validate glTF")
    # with `node -e`, process.argv is [node, arg1, arg2]
    out = subprocess.run([node, "-e", VALIDATE_JS, str(vdir), str(path)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def _face(n_side: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy grid surface in mm (n_side^2 vertices), triangulated."""
    u, v = np.meshgrid(np.linspace(-60, 60, n_side), np.linspace(-80, 80, n_side))
    verts = np.stack([u, v, 20 * np.cos(u / 40) * np.cos(v / 50)], -1).reshape(-1, 3)
    i = np.arange(n_side - 1)
    a = (i[:, None] * n_side + i[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n_side], 1), np.stack([a + 1, a + n_side + 1, a + n_side], 1)])
    return verts, faces


def _sequence(frames: int = 12, n_side: int = 12, seed: int = 0) -> Sequence:
    verts, faces = _face(n_side)
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, frames)[:, None, None]
    motion = rng.normal(size=(1,) + verts.shape) * 3.0
    vertices = verts[None] + np.sin(np.pi * t) * motion + t * np.array([0, 0, 5.0])
    labels = ["neutral"] * (frames // 2) + ["mouth_open"] * (frames - frames // 2)
    return Sequence(vertices, faces, np.arange(68) % len(verts), labels, fps=30.0, units="mm")


@pytest.mark.parametrize("kwargs", [{}, {"normals": "animated"}, {"normals": None, "max_targets": 5}])
def test_glb_passes_khronos_validator(tmp_path, kwargs):
    seq = _sequence()
    path = write_glb(seq, tmp_path / "face.glb", **kwargs)
    issues = _validate(path)
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]


@pytest.fixture(scope="module")
def big_glb(tmp_path_factory):
    seq = _sequence(frames=3, n_side=260)  # 67,600 vertices > 65,535
    return seq, write_glb(seq, tmp_path_factory.mktemp("big") / "big.glb", normals=None)


def test_glb_large_mesh_uses_uint32_indices(big_glb):
    seq, path = big_glb
    g = read_glb(path)
    idx_acc = g.gltf["accessors"][g.gltf["meshes"][0]["primitives"][0]["indices"]]
    assert idx_acc["componentType"] == 5125
    np.testing.assert_array_equal(g.faces, seq.faces)
    np.testing.assert_allclose(g.frames(), seq.vertices * 1e-3, atol=1e-6, rtol=0)


def test_glb_large_mesh_validates(big_glb):
    assert _validate(big_glb[1])["numErrors"] == 0


def test_glb_reads_back_every_frame_in_metres(tmp_path):
    seq = _sequence(frames=20)
    g = read_glb(write_glb(seq, tmp_path / "face.glb"))
    frames = g.frames()
    assert frames.shape == (20, seq.num_vertices, 3)
    np.testing.assert_allclose(frames, seq.vertices.astype(np.float64) * 1e-3, atol=1e-6, rtol=0)
    # 20 keyframe times, then the end at 20 / fps: the animation lasts frames / fps, the last frame held
    np.testing.assert_allclose(g.times, np.arange(21) / 30.0, atol=1e-6)
    np.testing.assert_array_equal(g.weights[:20], np.eye(20))  # frame i shows target i at weight 1
    np.testing.assert_array_equal(g.weights[20], g.weights[19])
    assert g.gltf["scenes"][0]["extras"]["labels"] == seq.labels
    assert g.gltf["asset"]["extras"]["source_units"] == "mm"


def test_max_targets_keeps_keyframes_and_interpolates_linearly(tmp_path):
    seq = _sequence(frames=21)
    g = read_glb(write_glb(seq, tmp_path / "kf.glb", max_targets=5))
    keys = g.gltf["scenes"][0]["extras"]["keyframes"]
    assert keys == [0, 5, 10, 15, 20]
    np.testing.assert_allclose(g.frames(), seq.vertices[keys] * 1e-3, atol=1e-6, rtol=0)
    # between keys, LINEAR weights blend neighbouring keyframes: frame 7 plays at 2/5 of the way 5 -> 10
    mid = g.base + 0.6 * g.targets[1] + 0.4 * g.targets[2]
    expected = 0.6 * seq.vertices[5] + 0.4 * seq.vertices[10]
    np.testing.assert_allclose(mid, expected * 1e-3, atol=1e-6)
    assert len(g.gltf["scenes"][0]["extras"]["labels"]) == 21


def test_streaming_writer_matches_write_glb(tmp_path):
    seq = _sequence(frames=17)
    write_glb(seq, tmp_path / "whole.glb")
    with GlbWriter(tmp_path / "stream.glb", seq.faces, fps=seq.fps, units="mm",
                   landmark_indices=seq.landmark_indices) as w:
        for c in range(0, 17, 5):
            w.add(seq.vertices[c:c + 5], seq.labels[c:c + 5])
    assert (tmp_path / "stream.glb").read_bytes() == (tmp_path / "whole.glb").read_bytes()


def _keyframe_step_glb(path: Path) -> tuple[Sequence, Path]:
    seq = _sequence(frames=10)
    with GlbWriter(path, seq.faces, keyframe_step=4) as w:
        for t in range(10):
            w.add(seq.vertices[t], [seq.labels[t]])
    return seq, path


def test_streaming_keyframe_step_keeps_last_frame(tmp_path):
    seq, path = _keyframe_step_glb(tmp_path / "s.glb")
    g = read_glb(path)
    assert g.gltf["scenes"][0]["extras"]["keyframes"] == [0, 4, 8, 9]
    np.testing.assert_allclose(g.frames(), seq.vertices[[0, 4, 8, 9]] * 1e-3, atol=1e-6, rtol=0)
    np.testing.assert_allclose(g.times, np.array([0, 4, 8, 9, 10]) / 30.0, atol=1e-6)


def test_streaming_keyframe_step_validates(tmp_path):
    assert _validate(_keyframe_step_glb(tmp_path / "s.glb")[1])["numErrors"] == 0


def test_neutral_base_and_sequence_save_dispatch(tmp_path):
    seq = _sequence(frames=6)
    neutral = seq.vertices[0] - np.array([0, 0, 1.0], dtype=np.float32)
    g = read_glb(write_glb(seq, tmp_path / "n.glb", base=neutral))
    np.testing.assert_allclose(g.base, neutral * 1e-3, atol=1e-7)
    np.testing.assert_allclose(g.frames(), seq.vertices * 1e-3, atol=1e-6, rtol=0)
    assert seq.save(tmp_path / "via_save.glb", format="glb-frames") == tmp_path / "via_save.glb"
    assert read_glb(tmp_path / "via_save.glb").targets.shape == (6, seq.num_vertices, 3)
    # the default .glb is the compact basis: fewer targets, every vertex within 0.05 mm
    compact = read_glb(seq.save(tmp_path / "compact.glb"))
    assert len(compact.targets) < 6
    err = np.linalg.norm(compact.frames() * 1e3 - seq.vertices, axis=-1)
    assert err.max() <= 0.05


def test_failed_write_leaves_nothing(tmp_path):
    seq = _sequence(frames=4)
    with pytest.raises(InputError), GlbWriter(tmp_path / "x.glb", seq.faces) as w:
        w.add(seq.vertices)
        w.add(np.full((1, seq.num_vertices, 3), np.nan))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="units"):
        GlbWriter(tmp_path / "y.glb", seq.faces, units="furlong")


def test_gltf_path_is_refused_with_a_pointer_to_glb(tmp_path):
    """A .gltf path used to receive binary GLB bytes (a file no glTF JSON reader opens)."""
    seq = _sequence(frames=3)
    for kwargs in ({}, {"format": "glb"}, {"format": "gltf"}):
        with pytest.raises(OutputError, match=r"\.gltf.*name a \.glb path"):
            seq.save(tmp_path / "face.gltf", **kwargs)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fps", [float("inf"), 1e-300, 1e-40, 1e300, float("nan"), 0.0, -30.0])
def test_bad_fps_is_refused(tmp_path, fps):
    seq = _sequence(frames=3)
    with pytest.raises(InputError, match="fps must be a finite number from 0.01 to 1000"):
        GlbWriter(tmp_path / "x.glb", seq.faces, fps=fps)
    with pytest.raises(InputError, match="fps"):
        Sequence(seq.vertices, seq.faces, seq.landmark_indices, fps=fps)
    assert list(tmp_path.iterdir()) == []


def _extreme_fps_glbs(tmp_path: Path) -> list[tuple[float, Path]]:
    seq = _sequence(frames=40)
    out = []
    for fps in (0.01, 1000.0):
        s = Sequence(seq.vertices, seq.faces, seq.landmark_indices, seq.labels, fps=fps)
        out.append((fps, s.save(tmp_path / f"fps{fps:g}.glb")))
    return out


def test_glb_times_finite_and_increasing_at_the_fps_bounds(tmp_path):
    for fps, path in _extreme_fps_glbs(tmp_path):
        g = read_glb(path)
        assert np.all(np.isfinite(g.times)) and np.all(np.diff(g.times) > 0)
        assert g.times[-1] == pytest.approx(40 / fps, rel=1e-6)  # lasts frames / fps


def test_glb_at_the_fps_bounds_validates(tmp_path):
    for _, path in _extreme_fps_glbs(tmp_path):
        issues = _validate(path)
        assert issues["numErrors"] == 0, issues["messages"]


def test_glb_over_4_gib_is_refused_before_any_frame(tmp_path):
    """26,500 frames of a 5,000-vertex face is ~4.4 GiB: refused when the writer opens, with the reason."""
    faces = np.array([[0, 1, 2]])
    with pytest.raises(OutputError, match="4 GiB limit of the GLB format"):
        GlbWriter(tmp_path / "big.glb", faces, frames=26_500, num_vertices=5_000)
    # without the frame count up front, the writer refuses as soon as the frames added pass the limit:
    # here the (K + 1) x K one-hot weights of 33,000 keyframes alone take 4.06 GiB
    w = GlbWriter(tmp_path / "big2.glb", faces)
    w.add(np.zeros((32_000, 3, 3), dtype=np.float32))
    with pytest.raises(OutputError, match="4 GiB"):
        w.add(np.zeros((1_000, 3, 3), dtype=np.float32))
    assert list(tmp_path.iterdir()) == []


def test_spool_lives_beside_the_output_not_in_tmpdir(tmp_path, monkeypatch):
    """A full or missing $TMPDIR used to crash the GLB writer with a traceback (D13)."""
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "no-such-tmpdir"))
    seq = _sequence(frames=5)
    g = read_glb(write_glb(seq, tmp_path / "out" / "face.glb"))
    np.testing.assert_allclose(g.frames(), seq.vertices * 1e-3, atol=1e-6, rtol=0)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["face.glb"]


def test_disk_errors_become_one_line_output_errors(tmp_path, monkeypatch):
    import errno

    import facemotion_runtime.gltf as gltf

    def full(self, a):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(gltf.GlbWriter, "_spool_write", full)
    seq = _sequence(frames=5)
    with pytest.raises(OutputError, match=r"No space left on device; free some disk space") as err:
        seq.save(tmp_path / "new" / "deeper" / "face.glb", format="glb-frames")
    assert "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []  # nor the parent folders it created
    # the compact .glb (the default) spools its frames too
    import facemotion_runtime.glb_io as glb_io

    monkeypatch.setattr(glb_io.AtomicSpool, "write", lambda self, a: full(self, a))
    with pytest.raises(OutputError, match=r"No space left on device") as err:
        seq.save(tmp_path / "new" / "deeper" / "face.glb")
    assert "\n" not in str(err.value)
    assert list(tmp_path.iterdir()) == []
