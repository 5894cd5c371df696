"""One 30-frame transition, end to end, three ways (each call returns the frames (30, N, 3) mm).

* :class:`ApiTransition` -- the product: ``FaceMotion.generate([a, b])`` on a models folder
  (onnxruntime generator, SRVF integration in numpy, onnxruntime decoder, displacement, ``Sequence``).
* :class:`OrtTransition` -- the same stages written out here on two ONNX files (no manifest needed).
* :class:`TorchTransition` -- the torch-eager baseline: torch generator + the same numpy SRVF
  integration + torch decoder, CPU, ``torch.no_grad``.
Thread counts: onnxruntime ``intra_op_num_threads``; torch ``set_num_threads`` and numpy's BLAS
through :func:`benchmarks.timing.threads` (the caller wraps the timing in it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from facemotion_runtime.motion import Motion, displace, landmark_track
from facemotion_runtime.sphere import normalise_point

from .bench_models import Face

LATENT = 128


def _z(seed: int = 0, batch: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((batch, LATENT)).astype(np.float32)


def _play(srvf: np.ndarray, amplitude: np.ndarray, lm: np.ndarray) -> np.ndarray:
    """Unit SRVF (29, 68, 3) + amplitude -> landmark displacements (30, 68, 3) float32 from neutral ``lm``."""
    motion = Motion(normalise_point(np.asarray(srvf, np.float64)), np.maximum(float(amplitude), 0.0))
    return (landmark_track(motion, lm, reference=lm) - lm).astype(np.float32)


class ApiTransition:
    """``FaceMotion.generate([start, end], frames=30)`` on ``models_dir`` with ``threads`` threads."""

    def __init__(self, models_dir: Path, threads: int, labels: tuple[str, str] | None = None,
                 chunk: int | None = None):
        from facemotion_runtime.api import FaceMotion

        self.fm = FaceMotion.load(models_dir, threads=threads)
        self.labels = list(labels or self.fm.labels[:2])
        if chunk is not None:  # frames per decoder run (FaceMotion.decode_chunk)
            self.fm.decode_chunk = int(chunk)

    def __call__(self, frames: int = 30, transitions: int = 1) -> np.ndarray:
        labels = (self.labels * (transitions + 1))[:transitions + 1]
        return self.fm.generate(labels, seed=0, frames=frames).vertices


class OrtTransition:
    """The transition stages on a generator and a decoder ONNX file, with onnxruntime."""

    def __init__(self, generator: Path, decoder: Path, face: Face, threads: int):
        import onnxruntime as ort
        from facemotion_runtime.session import session_options

        prov = ["CPUExecutionProvider"]
        self.gen = ort.InferenceSession(str(generator), session_options(threads), providers=prov)
        self.dec = ort.InferenceSession(str(decoder), session_options(threads), providers=prov)
        self.neutral = face.neutral.astype(np.float32)
        self.lm = face.neutral[face.landmarks]

    def __call__(self) -> np.ndarray:
        srvf, amp = self.gen.run(None, {"z": _z(), "start": np.zeros(1, np.int64), "end": np.ones(1, np.int64)})
        d_lm = _play(srvf[0], amp[0], self.lm)
        return displace(self.neutral, self.dec.run(None, {"landmark_displacement": d_lm})[0])


class TorchTransition:
    """The torch-eager baseline on the torch modules (same weights as their ONNX exports)."""

    def __init__(self, generator, decoder, face: Face):
        import torch

        self.torch = torch
        self.gen, self.dec = generator.eval(), decoder.eval()
        self.neutral = face.neutral.astype(np.float32)
        self.lm = face.neutral[face.landmarks]

    def __call__(self) -> np.ndarray:
        torch = self.torch
        with torch.no_grad():
            srvf, amp = self.gen(torch.from_numpy(_z()), torch.zeros(1, dtype=torch.int64),
                                 torch.ones(1, dtype=torch.int64))
            d_lm = _play(srvf[0].numpy(), amp[0].item(), self.lm)
            d = self.dec(torch.from_numpy(d_lm)).numpy()
        return displace(self.neutral, d)
