"""The shipped ``models/`` folder (built by ``python -m export.build_default_models``), where present.

Skipped, with the reason, until the default models have been built.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
from facemotion_runtime import FaceMotion
from facemotion_runtime.models import ModelBundle, read_manifest

MODELS = Path(__file__).resolve().parents[1] / "models"
pytestmark = pytest.mark.skipif(not (MODELS / "manifest.json").is_file(),
                                reason="models/ not built yet (python -m export.build_default_models)")


def test_manifest_and_sizes():
    files = read_manifest(MODELS)["files"]
    assert set(files) == {"generator.onnx", "decoder.onnx", "face.ply"}
    for name in ("generator.onnx", "decoder.onnx"):
        assert (MODELS / name).stat().st_size < 8 * 2**20
    assert sum((MODELS / n).stat().st_size for n in files) < 10 * 2**20


def test_contract_and_provenance():
    b = ModelBundle.load(MODELS)
    gc, dc = b.generator_contract, b.decoder_contract
    assert gc.labels[0] == "neutral" and len(gc.labels) == 13 and gc.frames == 30
    assert len(dc.landmarks) == 68 and dc.num_vertices == len(b.face.vertices)
    for source in (gc.training_data, dc.training_data):  # only our own procedural face feeds what ships
        assert "procedural" in source and "ict" not in source.lower()
    assert "build_default_models" in gc.training_command and "build_default_models" in dc.training_command


def test_generate_smoke():
    fm = FaceMotion.load(MODELS, threads=1)
    seq = fm.generate(["neutral", "mouth_open", "neutral"], seed=0, frames=10)
    assert seq.num_frames == 19 and np.isfinite(seq.vertices).all()
    d = np.linalg.norm(seq.vertices - fm.face.vertices, axis=-1)
    assert d[0].mean() < 1.0  # the neutral start decodes close to the neutral face (mm)
    # every frame is the neutral plus the shipped decoder's output for the frame's landmark displacement, run
    # here in a separate onnxruntime session: equal up to float32 rounding (the build's parity is ~1e-6 mm)
    track, labels = fm.landmark_track(["neutral", "mouth_open", "neutral"], seed=0, frames=10)
    assert labels == seq.labels
    sess = ort.InferenceSession(str(MODELS / "decoder.onnx"), providers=["CPUExecutionProvider"])
    x = (track - fm.face.vertices[fm.landmark_indices]).astype(np.float32)
    dense = np.concatenate([sess.run(None, {"landmark_displacement": x[i:i + 1]})[0] for i in range(len(x))])
    assert np.abs(seq.vertices - (fm.face.vertices + dense)).max() < 1e-3
