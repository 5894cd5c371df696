"""Generation with a trained Motion3DGAN, in numpy on top of a generator callable.

A *generator callable* maps ``(z (B, 128) float32, start (B,) int64, end (B,) int64)`` to
``(srvf (B, 29, 68, 3) unit, amplitude (B,))`` numpy arrays: :func:`torch_callable` wraps the torch
module of :func:`training.gan.train.load_generator`; an onnxruntime session of the exported model
has the same signature, so the runtime can mirror these functions exactly.

Conventions (mirror them in the runtime):

* Noise: ``z = np.random.default_rng(seed).standard_normal((count, 128)).astype(np.float32)``; a
  composed sequence of k transitions draws ``(k, 128)`` (one row per transition) the same way; a batch
  of ``n`` samples draws ``(n, 128)`` / ``(n, k, 128)``.
* Start configuration of a transition from label ``a`` on a face with neutral landmarks ``N`` (mm):
  ``N + prototypes[a] * scale(N)`` (prototypes are normalised apex displacements; ``scale`` is the
  Frobenius norm of the centred ``N``, :func:`facemotion_runtime.normalise.normalise`). Neutral: ``N``.
* A transition plays with ``motion.landmark_track((unit, amplitude), start, reference=N)``: 30 frames (mm).
* A composed sequence A->B->C...: transition i starts from the last frame of transition i-1; the result
  has ``1 + 29 k`` frames (shared frames are not repeated).
* Interpolation between two generated motions: unit SRVFs along ``sphere.geodesic``, amplitudes linearly.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import torch
from facemotion_runtime import errors, sphere
from facemotion_runtime.motion import landmark_track
from facemotion_runtime.normalise import normalise

GeneratorFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
NOISE_DIM = 128


def torch_callable(module: torch.nn.Module) -> GeneratorFn:
    """Wrap an export-contract generator module as a numpy generator callable."""

    def call(z: np.ndarray, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            q, a = module(torch.as_tensor(np.asarray(z, np.float32)), torch.as_tensor(np.asarray(start, np.int64)),
                          torch.as_tensor(np.asarray(end, np.int64)))
        return q.numpy().astype(np.float64), a.numpy().astype(np.float64)

    return call


def label_index(label: str | int, labels: Sequence[str]) -> int:
    """Index of a label name (or a checked index) in ``labels``."""
    if isinstance(label, (int, np.integer)):
        if not 0 <= int(label) < len(labels):
            raise errors.LabelError(f"label index {label} is outside 0..{len(labels) - 1}")
        return int(label)
    if label not in labels:
        raise errors.LabelError(f"unknown label '{label}'; the model knows: {', '.join(labels)}")
    return list(labels).index(label)


def noise(seed: int, *shape: int) -> np.ndarray:
    """The noise of one seed, ``shape + (128,)`` float32."""
    return np.random.default_rng(seed).standard_normal((*shape, NOISE_DIM)).astype(np.float32)


def start_landmarks(neutral: np.ndarray, label: int, prototypes: np.ndarray) -> np.ndarray:
    """The apex configuration of ``label`` on a face: ``neutral + prototypes[label] * scale``, mm."""
    neutral = np.asarray(neutral, dtype=np.float64)
    return neutral + np.asarray(prototypes, np.float64)[label] * normalise(neutral).scale


def sample_motions(gen: GeneratorFn, start: int, end: int, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` motions of one pair: unit SRVFs (count, 29, 68, 3) and amplitudes (count,)."""
    s = np.full(count, start, np.int64)
    return gen(noise(seed, count), s, np.full(count, end, np.int64))


def transition(gen: GeneratorFn, neutral: np.ndarray, start: str | int, end: str | int, seed: int,
               labels: Sequence[str], prototypes: np.ndarray, count: int | None = None,
               start_config: np.ndarray | None = None) -> np.ndarray:
    """A 30-frame landmark track (mm) from ``start`` to ``end`` on the face with ``neutral`` landmarks.

    ``count`` samples at once give ``(count, 30, 68, 3)``. ``start_config`` (68, 3) overrides the start
    configuration (default: :func:`start_landmarks`).
    """
    a, b = label_index(start, labels), label_index(end, labels)
    unit, amp = sample_motions(gen, a, b, 1 if count is None else count, seed)
    s0 = start_landmarks(neutral, a, prototypes) if start_config is None else np.asarray(start_config, np.float64)
    track = landmark_track((unit, amp), np.broadcast_to(s0, unit.shape[:1] + s0.shape[-2:]), reference=neutral)
    return track[0] if count is None else track


def compose(gen: GeneratorFn, neutral: np.ndarray, sequence: Sequence[str | int], seed: int,
            labels: Sequence[str], prototypes: np.ndarray, count: int | None = None,
            start_config: np.ndarray | None = None) -> np.ndarray:
    """A composed sequence over the labels ``sequence`` (>= 2): ``(1 + 29 k, 68, 3)`` mm for k transitions.

    Transition i starts from the last frame of transition i-1. ``count`` samples: ``(count, 1 + 29 k, 68, 3)``,
    with noise ``(count, k, 128)`` from ``seed``.
    """
    idx = [label_index(x, labels) for x in sequence]
    if len(idx) < 2:
        raise errors.InputError("a composed sequence needs at least two labels (one transition)")
    n = 1 if count is None else count
    z = noise(seed, n, len(idx) - 1)
    neutral = np.asarray(neutral, np.float64)
    cur = start_landmarks(neutral, idx[0], prototypes) if start_config is None else np.asarray(start_config)
    cur = np.broadcast_to(cur, (n, *neutral.shape[-2:]))
    parts = [cur[:, None]]
    for i, (a, b) in enumerate(zip(idx[:-1], idx[1:])):
        unit, amp = gen(z[:, i], np.full(n, a, np.int64), np.full(n, b, np.int64))
        track = landmark_track((unit, amp), cur, reference=neutral)
        parts.append(track[:, 1:])
        cur = track[:, -1]
    out = np.concatenate(parts, axis=1)
    return out[0] if count is None else out


def interpolate(gen: GeneratorFn, neutral: np.ndarray, start: str | int, end: str | int, seed_a: int,
                seed_b: int, steps: int, labels: Sequence[str], prototypes: np.ndarray) -> np.ndarray:
    """Tracks ``(steps, 30, 68, 3)`` mm along the geodesic between the motions of ``seed_a`` and ``seed_b``."""
    a, b = label_index(start, labels), label_index(end, labels)
    qa, la = sample_motions(gen, a, b, 1, seed_a)
    qb, lb = sample_motions(gen, a, b, 1, seed_b)
    tau = np.linspace(0.0, 1.0, steps)
    unit = sphere.geodesic(qa[0], qb[0], tau)
    amp = (1 - tau) * la[0] + tau * lb[0]
    s0 = np.broadcast_to(start_landmarks(neutral, a, prototypes), (steps, *np.shape(neutral)[-2:]))
    return landmark_track((unit, amp), s0, reference=neutral)


def pairwise_distance(tracks: np.ndarray) -> float:
    """Mean per-landmark Euclidean distance (input units) over all pairs of tracks ``(n, T, k, 3)``."""
    t = np.asarray(tracks, np.float64)
    d = np.linalg.norm(t[:, None] - t[None], axis=-1).mean(axis=(-2, -1))
    n = len(t)
    return float(d.sum() / max(n * (n - 1), 1))
