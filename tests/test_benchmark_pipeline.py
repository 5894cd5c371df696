"""The benchmark's three transition paths (API, onnxruntime stages, torch eager) run the runtime's composition."""

from __future__ import annotations

import numpy as np
from _standins import StandInDecoder, StandInGenerator, cached_models, face_mesh

from benchmarks.bench_models import Face
from benchmarks.pipeline import ApiTransition, OrtTransition, TorchTransition


def test_ort_and_torch_stages_give_the_api_frames(tmp_path_factory):
    models = cached_models(tmp_path_factory)
    v, f, lm = face_mesh()
    face = Face("standin", v, f, lm)
    api = ApiTransition(models, threads=1)()
    assert api.shape == (30, len(v), 3)
    ort_frames = OrtTransition(models / "generator.onnx", models / "decoder.onnx", face, threads=1)()
    np.testing.assert_allclose(ort_frames, api, atol=1e-4)  # same ONNX files, same composition (float32 out)
    torch_frames = TorchTransition(StandInGenerator(seed=0), StandInDecoder(v, seed=0), face, models / "generator.onnx")()
    np.testing.assert_allclose(torch_frames, api, atol=1e-3)  # the modules the ONNX files were exported from
    assert np.abs(api - v).max() > 1.0  # the transition moves the face (mm)
