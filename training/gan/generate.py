"""Torch glue for generation: a trained Motion3DGAN as a generator callable, and a diversity helper.

The composition itself (noise, start landmarks, re-sampling, integration, anchoring, interpolation)
lives once in :mod:`facemotion_runtime.compose`, written over a *generator callable*
``(z (B, 128) float32, start (B,) int64, end (B,) int64) -> (unit srvf (B, 29, 68, 3), amplitude (B,))``.
:func:`torch_callable` wraps the torch module of :func:`training.gan.train.load_generator` to that
contract, so a checkpoint runs through exactly the numpy code that ships
(:func:`facemotion_runtime.compose.onnx_callable` wraps its ONNX export the same way).
"""

from __future__ import annotations

import numpy as np
import torch
from facemotion_runtime.compose import GeneratorFn


def torch_callable(module: torch.nn.Module) -> GeneratorFn:
    """Wrap an export-contract generator module as a numpy generator callable."""

    def call(z: np.ndarray, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            q, a = module(torch.as_tensor(np.asarray(z, np.float32)), torch.as_tensor(np.asarray(start, np.int64)),
                          torch.as_tensor(np.asarray(end, np.int64)))
        return q.numpy(), a.numpy()

    return call


def pairwise_distance(tracks: np.ndarray) -> float:
    """Mean per-landmark Euclidean distance (input units) over all pairs of tracks ``(n, T, k, 3)``."""
    t = np.asarray(tracks, np.float64)
    d = np.linalg.norm(t[:, None] - t[None], axis=-1).mean(axis=(-2, -1))
    n = len(t)
    return float(d.sum() / max(n * (n - 1), 1))
