"""One 30-frame transition, end to end, three ways (each call returns the frames (30, N, 3) mm).

* :class:`ApiTransition` -- the product: ``FaceMotion.generate([a, b])`` on a models folder
  (onnxruntime generator, SRVF integration in numpy, onnxruntime decoder, displacement, ``Sequence``).
* :class:`OrtTransition` -- the same stages on two ONNX files (no manifest needed): the generator
  session through :func:`facemotion_runtime.compose.compose`, then the decoder session.
* :class:`TorchTransition` -- the torch-eager baseline: the torch generator (``torch_callable``) through
  the same :func:`~facemotion_runtime.compose.compose` + torch decoder, CPU, ``torch.no_grad``.
All three play ``labels[0] -> labels[1]`` with seed 0 (labels and prototypes from the generator's ONNX
metadata, :func:`generator_contract`). Thread counts: onnxruntime ``intra_op_num_threads``; torch
``set_num_threads`` and numpy's BLAS through :func:`benchmarks.timing.threads` (the caller wraps the timing in it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from facemotion_runtime.compose import GeneratorFn, compose, onnx_callable
from facemotion_runtime.models import GeneratorContract, parse_generator
from facemotion_runtime.motion import displace

from .bench_models import Face


def generator_contract(generator_onnx: Path) -> GeneratorContract:
    """Labels, prototypes and latent size from a generator ONNX file's metadata."""
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(generator_onnx), load_external_data=False).metadata_props}
    return parse_generator(meta, Path(generator_onnx).name)


def _displacements(gen: GeneratorFn, contract: GeneratorContract, lm: np.ndarray) -> np.ndarray:
    """Landmark displacements (30, 68, 3) float32 of ``labels[0] -> labels[1]``, seed 0, from neutral ``lm``."""
    track = compose(gen, lm, [0, 1], 0, contract.labels, contract.prototypes, latent_dim=contract.latent_dim)
    return (track - lm).astype(np.float32)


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
        self.gen = onnx_callable(ort.InferenceSession(str(generator), session_options(threads), providers=prov))
        self.dec = ort.InferenceSession(str(decoder), session_options(threads), providers=prov)
        self.contract = generator_contract(generator)
        self.neutral = face.neutral.astype(np.float32)
        self.lm = face.neutral[face.landmarks]

    def __call__(self) -> np.ndarray:
        d_lm = _displacements(self.gen, self.contract, self.lm)
        return displace(self.neutral, self.dec.run(None, {"landmark_displacement": d_lm})[0])


class TorchTransition:
    """The torch-eager baseline on the torch modules (same weights as their ONNX exports, whose metadata
    ``generator_onnx`` gives the labels and prototypes)."""

    def __init__(self, generator, decoder, face: Face, generator_onnx: Path):
        import torch

        from training.gan.generate import torch_callable

        self.torch = torch
        self.gen, self.dec = torch_callable(generator.eval()), decoder.eval()
        self.contract = generator_contract(generator_onnx)
        self.neutral = face.neutral.astype(np.float32)
        self.lm = face.neutral[face.landmarks]

    def __call__(self) -> np.ndarray:
        d_lm = _displacements(self.gen, self.contract, self.lm)
        with self.torch.no_grad():
            d = self.dec(self.torch.from_numpy(d_lm)).numpy()
        return displace(self.neutral, d)
