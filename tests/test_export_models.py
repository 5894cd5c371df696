"""The shipped ``models/`` folder (built by ``python -m export.build_default_models``: ICT-FaceKit, coma-emotions).

Skipped, with the reason, until the default models have been built. Everything is read from the bundle
(manifest, metadata), not assumed.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
from facemotion_runtime import FaceMotion
from facemotion_runtime.models import ModelBundle, read_manifest

REPO = Path(__file__).resolve().parents[1]
MODELS = REPO / "models"
pytestmark = pytest.mark.skipif(not (MODELS / "manifest.json").is_file(),
                                reason="models/ not built yet (python -m export.build_default_models)")


def _readme_first_command() -> str:
    text = (REPO / "README.md").read_text()
    return re.search(r"```bash\n(.*?)\n```", text, re.S).group(1)


def test_manifest_files_and_budget():
    from export.build_default_models import MAX_BUNDLE_BYTES, MODEL_BUDGET

    files = read_manifest(MODELS)["files"]
    assert set(files) == {"generator.onnx", "decoder.onnx", "face.ply", "rig.npz", "linear.npz", "landmark_fit.npz",
                          "LICENSE-ICT-FaceKit.txt"}
    sizes = {n: (MODELS / n).stat().st_size for n in [*files, "manifest.json"]}
    for name, size in sizes.items():
        assert size <= MODEL_BUDGET[name], (name, size)
    assert sum(sizes.values()) <= MAX_BUNDLE_BYTES < 20 * 2**20


def test_contract_provenance_and_licence():
    from training.data.recipes import COMA_LABELS, EMOTION_LABELS

    b = ModelBundle.load(MODELS)
    gc, dc = b.generator_contract, b.decoder_contract
    assert gc.labels == COMA_LABELS + EMOTION_LABELS[1:] and gc.frames == 30
    assert {"angry", "disgust", "fear", "happy", "sad", "surprise"} <= set(gc.labels)
    assert len(dc.landmarks) == 68 and dc.num_vertices == len(b.face.vertices)
    for source in (gc.training_data, dc.training_data):
        assert "synth:coma-emotions:ict" in source
    assert "build_default_models" in gc.training_command and "build_default_models" in dc.training_command
    manifest = read_manifest(MODELS)
    assert "ICT-FaceKit" in manifest["source"]["face"] and manifest["source"]["licence"] == "LICENSE-ICT-FaceKit.txt"
    notice = (MODELS / "LICENSE-ICT-FaceKit.txt").read_text()
    assert "MIT License" in notice and "USC Institute for Creative Technologies" in notice
    ict_licence = REPO.parent / "shared" / "data" / "ict-face" / "LICENSE"
    if ict_licence.is_file():
        assert notice == ict_licence.read_text()


def test_default_kind_is_the_most_accurate_and_numbers_are_recorded():
    spec = read_manifest(MODELS)["decoders"]
    scores = spec["scores"]
    kinds = sorted(spec["kinds"])
    assert kinds == ["linear", "rig", "s2d"]
    dense = {k: scores[k]["dense_mm"] for k in kinds}
    assert spec["default"] == min(dense, key=dense.get)
    assert scores["pca220_mm"] > 0 and scores["frames"] > 100 and scores["seed"] != 0
    for k in kinds:
        assert 0 <= scores[k]["landmarks"]["weight_mae"] < 0.5
    assert ModelBundle.load(MODELS).default_decoder == spec["default"]


@pytest.mark.parametrize("kind", ["s2d", "linear", "rig"])
def test_every_kind_generates_on_the_ict_face(kind):
    fm = FaceMotion.load(MODELS, threads=1, decoder=kind)
    seq = fm.generate(["neutral", "happy", "surprise", "mouth_open", "neutral"], seed=0, frames=10)
    f = np.asarray(fm.face.faces)
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    edges = np.concatenate([edges, edges[:, ::-1]])  # both directions: each vertex's neighbours
    degree = np.bincount(edges[:, 0], minlength=len(fm.face.vertices))
    assert seq.num_frames == 37 and seq.num_vertices == len(fm.face.vertices) > 10000
    assert np.isfinite(seq.vertices).all()
    d = np.linalg.norm(seq.vertices - fm.face.vertices, axis=-1)
    assert d[0].mean() < 1.0 and d.max() < 100.0  # neutral start near the face; nothing flies off (mm)
    assert d.mean(1).max() > 0.5  # it visibly moves
    w = seq.blendshapes
    assert w.shape == (37, 52) and w.min() >= 0 and w.max() <= 1
    j = seq.blendshape_names.index("jawOpen")
    assert w[27, j] > w[0, j] + 0.1  # mouth_open's apex opens the jaw
    track, _ = fm.landmark_track(["neutral", "happy", "surprise", "mouth_open", "neutral"], seed=0, frames=10)
    if kind != "rig":  # landmark-exact (issue 14): the decoded landmark vertices are the generated landmarks
        assert np.linalg.norm(seq.landmarks - track, axis=-1).max() < 0.05
    if kind == "s2d":  # every frame is the neutral plus the shipped decoder's output, run here in a separate
        # onnxruntime session, then the manifest's smoothing steps and landmark_fit.npz: equal up to float32
        # rounding (the build's parity is ~1e-6 mm)
        sess = ort.InferenceSession(str(MODELS / "decoder.onnx"), providers=["CPUExecutionProvider"])
        x = (track - fm.face.vertices[fm.landmark_indices]).astype(np.float32)
        dense = np.concatenate([sess.run(None, {"landmark_displacement": x[i:i + 1]})[0] for i in range(len(x))])
        smooth = fm.bundle.decoders["kinds"]["s2d"]["smooth"]
        for _ in range(smooth["iterations"]):
            nbr = np.zeros_like(dense)
            np.add.at(nbr, (slice(None), edges[:, 0]), dense[:, edges[:, 1]])
            dense = (1 - smooth["step"]) * dense + smooth["step"] * nbr / degree[None, :, None]
        with np.load(MODELS / "landmark_fit.npz") as z:
            w = z["weights"].astype(np.float32)
        dense = dense + np.einsum("vk,tkc->tvc", w, x - dense[:, fm.landmark_indices])
        assert np.abs(seq.vertices - (fm.face.vertices + dense)).max() < 1e-3


def test_readme_first_command_labels_exist():
    cmd = _readme_first_command()
    labels = re.search(r"--sequence (\S+)", cmd).group(1).split(",")
    fm = FaceMotion.load(MODELS, threads=1)
    assert all(lab in fm.labels for lab in labels)
    meta = json.loads((MODELS / "manifest.json").read_text())
    assert meta["files"]["face.ply"]["kind"] == "face"


def test_arkit_results_measured_the_shipped_decoders():
    path = REPO / "docs" / "results" / "arkit.json"
    if not path.is_file():
        pytest.skip("docs/results/arkit.json not written yet (python -m benchmarks.arkit)")
    res = json.loads(path.read_text())
    files = read_manifest(MODELS)["files"]
    assert res["model_sha256"] and all(files[n]["sha256"] == sha for n, sha in res["model_sha256"].items())
    assert res["default_decoder"] == ModelBundle.load(MODELS).default_decoder
    for key in ("weight_mae", "rig_from_weights_mm", "s2d_mm", "pca220_mm"):
        assert res[key] > 0
