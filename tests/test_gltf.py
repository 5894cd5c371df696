"""Binary glTF output: the Khronos validator finds no errors, and the file reads back to the sequence.

The validator is the npm package ``gltf-validator`` (install: ``npm install gltf-validator`` in a
folder named by ``$GLTF_VALIDATOR_DIR``, or in the repository's or its parent's ``tools/`` or root).
The validator test is skipped, with the reason, only when node or the package is absent.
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
from facemotion_runtime.errors import InputError
from facemotion_runtime.gltf import GlbWriter, read_glb, write_glb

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
        str(p) for p in (ROOT, ROOT / "tools", ROOT.parent / "tools", ROOT.parent)]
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


def test_glb_large_mesh_uses_uint32_indices_and_validates(tmp_path):
    seq = _sequence(frames=3, n_side=260)  # 67,600 vertices > 65,535
    path = write_glb(seq, tmp_path / "big.glb", normals=None)
    g = read_glb(path)
    idx_acc = g.gltf["accessors"][g.gltf["meshes"][0]["primitives"][0]["indices"]]
    assert idx_acc["componentType"] == 5125
    np.testing.assert_array_equal(g.faces, seq.faces)
    assert _validate(path)["numErrors"] == 0


def test_glb_reads_back_every_frame_in_metres(tmp_path):
    seq = _sequence(frames=20)
    g = read_glb(write_glb(seq, tmp_path / "face.glb"))
    frames = g.frames()
    assert frames.shape == (20, seq.num_vertices, 3)
    np.testing.assert_allclose(frames, seq.vertices.astype(np.float64) * 1e-3, atol=1e-6, rtol=0)
    np.testing.assert_allclose(g.times, np.arange(20) / 30.0, atol=1e-6)
    np.testing.assert_array_equal(g.weights, np.eye(20))  # frame i shows target i at weight 1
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


def test_streaming_keyframe_step_keeps_last_frame(tmp_path):
    seq = _sequence(frames=10)
    with GlbWriter(tmp_path / "s.glb", seq.faces, keyframe_step=4) as w:
        for t in range(10):
            w.add(seq.vertices[t], [seq.labels[t]])
    g = read_glb(tmp_path / "s.glb")
    assert g.gltf["scenes"][0]["extras"]["keyframes"] == [0, 4, 8, 9]
    np.testing.assert_allclose(g.frames(), seq.vertices[[0, 4, 8, 9]] * 1e-3, atol=1e-6, rtol=0)
    assert _validate(tmp_path / "s.glb")["numErrors"] == 0


def test_neutral_base_and_sequence_save_dispatch(tmp_path):
    seq = _sequence(frames=6)
    neutral = seq.vertices[0] - np.array([0, 0, 1.0], dtype=np.float32)
    g = read_glb(write_glb(seq, tmp_path / "n.glb", base=neutral))
    np.testing.assert_allclose(g.base, neutral * 1e-3, atol=1e-7)
    np.testing.assert_allclose(g.frames(), seq.vertices * 1e-3, atol=1e-6, rtol=0)
    assert seq.save(tmp_path / "via_save.glb") == tmp_path / "via_save.glb"
    assert read_glb(tmp_path / "via_save.glb").targets.shape == (6, seq.num_vertices, 3)


def test_failed_write_leaves_nothing(tmp_path):
    seq = _sequence(frames=4)
    with pytest.raises(InputError), GlbWriter(tmp_path / "x.glb", seq.faces) as w:
        w.add(seq.vertices)
        w.add(np.full((1, seq.num_vertices, 3), np.nan))
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(InputError, match="units"):
        GlbWriter(tmp_path / "y.glb", seq.faces, units="furlong")
