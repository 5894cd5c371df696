"""ARKit outputs through the one output layer, on the bundled (ICT-FaceKit) models: weights files, the
ARKit .glb, and the compact default .glb against the one-target-per-frame layout (issue 12, items 4-5)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from facemotion_runtime import FaceMotion
from facemotion_runtime.arkit_files import read_arkit_csv, read_arkit_json
from facemotion_runtime.arkit_names import ARKIT_NAMES
from facemotion_runtime.errors import OutputError
from facemotion_runtime.gltf_read import read_glb

LABELS = ["neutral", "high_smile", "mouth_open", "neutral"]  # 88 frames, the example


@pytest.fixture(scope="module")
def fm():
    fm = FaceMotion.load(threads=1)
    if fm.bundle.arkit_rig() is None:
        pytest.skip("the bundled models have no ARKit rig")
    return fm


@pytest.fixture(scope="module")
def seq(fm):
    return fm.generate(LABELS, seed=0)


def test_weights_files_hold_the_sequence_blendshapes(fm, seq, tmp_path):
    assert seq.num_frames == 88 and seq.blendshapes.shape == (88, 52)
    w, fps = read_arkit_json(fm.generate_to(tmp_path / "w.json", LABELS, seed=0))
    assert fps == 30.0 and np.abs(w - seq.blendshapes).max() < 1e-6
    w_csv, times = read_arkit_csv(fm.generate_to(tmp_path / "w.csv", LABELS, seed=0))
    assert np.abs(w_csv - seq.blendshapes).max() < 1e-7 + 1e-8 and len(times) == 88
    # Sequence.save writes the same weights
    w2, _ = read_arkit_json(seq.save(tmp_path / "s.json"))
    np.testing.assert_array_equal(w2, w)


def test_arkit_glb_is_the_rig_driven_by_the_weights(fm, seq, tmp_path):
    path = fm.generate_to(tmp_path / "a.glb", LABELS, seed=0, format="arkit-glb")
    g = read_glb(path)
    assert g.target_names == list(ARKIT_NAMES) and len(g.times) == 89
    deltas = fm.bundle.arkit_rig().deltas
    want = fm.face.vertices + np.einsum("tk,knc->tnc", seq.blendshapes, deltas)
    assert np.linalg.norm(g.frames() * 1e3 - want, axis=-1).max() < 0.02  # int16 quantization
    # about 52 x N vertices plus T x 52 weights, not T x N
    assert path.stat().st_size < 1.2 * (52 + 1) * fm.face.vertices.size * 2 + 2e6


def test_compact_glb_is_a_fifth_of_the_per_frame_layout_within_0_05_mm(fm, seq, tmp_path):
    compact = fm.generate_to(tmp_path / "c.glb", LABELS, seed=0)
    frames = fm.generate_to(tmp_path / "f.glb", LABELS, seed=0, format="glb-frames")
    assert compact.stat().st_size * 5 <= frames.stat().st_size
    err = np.linalg.norm(read_glb(compact).frames() * 1e3 - seq.vertices, axis=-1)
    assert err.max() <= 0.05


def test_arkit_glb_needs_arkit_shapes(seq, tmp_path):
    with pytest.raises(OutputError, match="ARKit shapes"):
        seq.save(tmp_path / "x.glb", format="arkit-glb")
    assert list(tmp_path.iterdir()) == []


def test_cli_writes_csv_and_json(tmp_path):
    for name in ("w.csv", "w.json"):
        res = subprocess.run([sys.executable, "-m", "facemotion_runtime", "generate", "--sequence",
                              "neutral,happy,surprise,neutral", "--frames", "10", "--out", str(tmp_path / name)],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stderr
    w, _ = read_arkit_json(tmp_path / "w.json")
    w_csv, _ = read_arkit_csv(tmp_path / "w.csv")
    assert w.shape == (28, 52) and np.abs(w - w_csv).max() < 1e-6 and w.max() > 0.1
