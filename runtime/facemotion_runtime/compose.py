"""Composition of generated transitions into landmark tracks: the generation pipeline up to the decoder.

Everything here runs on a *generator callable* ``gen(z, start, end) -> (srvf, amplitude)``:
``z`` (B, latent) float32, ``start``/``end`` (B,) int64 label ids, ``srvf`` (B, 29, 68, 3) unit SRVFs and
``amplitude`` (B,) curve lengths. :func:`onnx_callable` wraps an onnxruntime session (what
:class:`~facemotion_runtime.FaceMotion` uses); a torch module wrapped to the same contract
(``training.gan.generate.torch_callable``) goes through exactly the same code, so what the GAN
evaluation scores is what ships.

Conventions (for labels ``[l0, ..., lk]``, k transitions, on a face with neutral landmarks ``N``, mm):

* Noise: ``np.random.default_rng(seed).standard_normal((count, k, latent))`` float32, one row per
  transition (``count=None``: ``(k, latent)``, the same numbers as ``count=1``), times ``variety`` in
  [0, 1] (default 1), :func:`noise`.
* Generator outputs are projected onto the unit sphere and amplitudes clipped at 0 (:func:`motions`).
* The first transition starts at ``N`` for "neutral", else at ``N + prototypes[l0] * scale(N)``
  (:func:`start_landmarks`; prototypes are normalised apex displacements, ``scale`` the Frobenius norm
  of the centred ``N``); transition i starts at the last frame of transition i-1.
* A transition is re-sampled in SRVF time to ``frames`` frames and integrated from its start with
  reference ``N`` (:func:`play`). The generator is conditioned on labels only: its motion ``a -> b`` is
  the move from ``a``'s apex to a ``b`` apex. A start that is not ``a``'s apex (the previous generated
  end, or a given ``start``) would carry its offset into the end and on through the sequence (drift), so
  the offset ``start - start_landmarks(a)`` is removed linearly along the transition (``anchor_apex``,
  :func:`apex_correction`): the end lands where the same motion from ``a``'s apex lands, i.e. on the
  generator's distribution of ``b`` apexes; a transition that starts at ``a``'s apex is unchanged.
  A transition that ends in "neutral" ends exactly on ``N`` (the generated end's offset is spread
  linearly over the transition, ``anchor_neutral``). Consecutive transitions share their boundary frame:
  ``k*(frames-1)+1`` frames.
* Interpolation: :func:`interpolate` blends two label pairs (same noise), :func:`interpolate_seeds` two
  seeds of one pair; unit SRVFs follow :func:`~.sphere.geodesic`, amplitudes and starts linearly.
"""

from __future__ import annotations

from collections.abc import Callable
from collections.abc import Sequence as Seq

import numpy as np

from . import sphere
from .errors import InputError, LabelError
from .motion import Motion, landmark_track
from .normalise import normalise
from .srvf import from_unit, resample_srvf, to_unit

GeneratorFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
LATENT_DIM = 128
FRAMES = 30  # frames of a generated transition (the SRVF has FRAMES - 1 samples)
NEUTRAL = "neutral"


def onnx_callable(session) -> GeneratorFn:
    """A generator callable over anything with onnxruntime's ``run(None, feeds)`` (a session, an OnnxModel)."""

    def call(z: np.ndarray, start: np.ndarray, end: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        srvf, amp = session.run(None, {"z": np.asarray(z, np.float32), "start": np.asarray(start, np.int64),
                                       "end": np.asarray(end, np.int64)})
        return srvf, amp

    return call


def label_ids(sequence: Seq[str | int], labels: Seq[str]) -> np.ndarray:
    """Label ids (int64) of names or checked indices in ``labels``."""
    out = []
    for lab in sequence:
        if isinstance(lab, (int, np.integer)):
            if not 0 <= int(lab) < len(labels):
                raise LabelError(f"label index {lab} is outside 0..{len(labels) - 1}")
            out.append(int(lab))
        elif lab in labels:
            out.append(list(labels).index(lab))
        else:
            raise LabelError(f"unknown label '{lab}'; valid labels: {', '.join(labels)}")
    return np.asarray(out, dtype=np.int64)


def check_variety(variety: float) -> float:
    """``variety`` as a float if it is in [0, 1], else :class:`InputError`."""
    try:
        value = float(variety)
    except (TypeError, ValueError):
        raise InputError(f"variety must be a number from 0 to 1, got {variety!r}") from None
    if not 0.0 <= value <= 1.0:
        raise InputError(f"variety must be from 0 (the most typical motion) to 1 (the generator's full range), "
                         f"got {variety!r}")
    return value


def noise(seed: int | None, *shape: int, latent_dim: int = LATENT_DIM, variety: float = 1.0) -> np.ndarray:
    """The noise of one seed, ``shape + (latent_dim,)`` float32 (``seed`` None: a random one), scaled by
    ``variety`` (the truncation trick: below 1, samples keep nearer the typical motion of their label pair;
    at 1 the generator's full range, the draws it was trained on)."""
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
        raise InputError(f"seed must be a non-negative integer (or None for a random one), got {seed!r}")
    z = np.random.default_rng(seed).standard_normal((*shape, latent_dim)).astype(np.float32)
    v = check_variety(variety)
    return z if v == 1.0 else z * np.float32(v)


def start_landmarks(neutral: np.ndarray, label: int, labels: Seq[str], prototypes: np.ndarray) -> np.ndarray:
    """The start configuration (68, 3) of label id ``label``: the neutral, or its prototype apex on this face."""
    if labels[label] == NEUTRAL:
        return np.array(neutral, dtype=np.float64)
    neutral = np.asarray(neutral, dtype=np.float64)
    return neutral + np.asarray(prototypes, np.float64)[label] * normalise(neutral).scale


def motions(gen: GeneratorFn, start: np.ndarray, end: np.ndarray, z: np.ndarray) -> Motion:
    """Generator outputs for label-id pairs: unit SRVFs (B, 29, 68, 3) float64 and amplitudes (B,) >= 0."""
    srvf, amp = gen(np.asarray(z, np.float32), np.asarray(start, np.int64), np.asarray(end, np.int64))
    return Motion(sphere.normalise_point(srvf), np.maximum(np.asarray(amp).astype(np.float64), 0.0))


def play(motion: Motion, frames: int, start: np.ndarray, neutral: np.ndarray) -> np.ndarray:
    """Motions ``(..., 29, 68, 3)`` re-sampled to ``frames`` frames, played from ``start``: ``(..., frames, 68, 3)`` mm."""
    if frames < 2:
        raise InputError(f"frames per transition must be >= 2, got {frames}")
    q = from_unit(motion.unit, motion.amplitude)
    q = resample_srvf(q, frames - 1) if frames - 1 != q.shape[-3] else q
    return landmark_track(to_unit(q), start, reference=neutral)


def apex_correction(track: np.ndarray, apex: np.ndarray) -> np.ndarray:
    """``track`` (..., frames, 68, 3) with its start's offset from ``apex`` (..., 68, 3) removed linearly.

    Frame 0 stays the start; the last frame moves by ``apex - start``: the end the same motion reaches
    from ``apex``.
    """
    ramp = np.linspace(0.0, 1.0, track.shape[-3])[:, None, None]
    return track + ramp * (np.asarray(apex, np.float64) - track[..., :1, :, :])


def compose(gen: GeneratorFn, neutral: np.ndarray, sequence: Seq[str | int], seed: int | None,
            labels: Seq[str], prototypes: np.ndarray, *, count: int | None = None, frames: int = FRAMES,
            start: np.ndarray | None = None, z: np.ndarray | None = None, anchor_neutral: bool = True,
            anchor_apex: bool = True, latent_dim: int = LATENT_DIM, variety: float = 1.0) -> np.ndarray:
    """The landmark track over the labels ``sequence`` (>= 2): ``(k*(frames-1)+1, 68, 3)`` mm for k transitions.

    ``neutral``: the face's neutral landmarks (68, 3). ``count`` samples at once (noise ``(count, k, latent)``
    from ``seed``, one generator call): ``(count, k*(frames-1)+1, 68, 3)``. ``start`` (68, 3) or
    ``(count, 68, 3)`` overrides the first start configuration; ``z`` ``(k, latent)`` / ``(count, k, latent)``
    overrides the noise. ``anchor_apex`` / ``anchor_neutral``: the end corrections of the module docstring.
    ``variety`` scales the seed's noise (:func:`noise`).
    """
    ids = label_ids(sequence, labels)
    if len(ids) < 2:
        raise InputError(f"give at least two labels (one transition), got {list(sequence)}")
    if frames < 2:
        raise InputError(f"frames per transition must be >= 2, got {frames}")
    n, k = 1 if count is None else int(count), len(ids) - 1
    z = noise(seed, n, k, latent_dim=latent_dim, variety=variety) if z is None else np.asarray(z, np.float32).reshape(n, k, -1)
    m = motions(gen, np.tile(ids[:-1], n), np.tile(ids[1:], n), z.reshape(n * k, -1))
    unit, amp = m.unit.reshape(n, k, *m.unit.shape[1:]), m.amplitude.reshape(n, k)
    neutral = np.asarray(neutral, dtype=np.float64)
    cur = start_landmarks(neutral, int(ids[0]), labels, prototypes) if start is None else np.asarray(start, np.float64)
    cur = np.broadcast_to(cur, (n, *neutral.shape[-2:]))
    parts = [cur[:, None]]
    ramp = np.linspace(0.0, 1.0, frames)[:, None, None]
    for i in range(k):
        track = play(Motion(unit[:, i], amp[:, i]), frames, cur, neutral)
        if anchor_apex:
            track = apex_correction(track, start_landmarks(neutral, int(ids[i]), labels, prototypes))
        if anchor_neutral and labels[ids[i + 1]] == NEUTRAL:
            track = track + ramp * (neutral - track[:, -1])[:, None]
        parts.append(track[:, 1:])
        cur = track[:, -1]
    out = np.concatenate(parts, axis=1)
    return out[0] if count is None else out


def transition(gen: GeneratorFn, neutral: np.ndarray, a: str | int, b: str | int, seed: int | None,
               labels: Seq[str], prototypes: np.ndarray, **kwargs) -> np.ndarray:
    """One transition ``a -> b``: :func:`compose` over two labels (same keywords)."""
    return compose(gen, neutral, [a, b], seed, labels, prototypes, **kwargs)


def frame_labels(names: Seq[str], frames: int = FRAMES) -> list[str]:
    """A label per frame of a composed track: a transition's first half is its start label, the rest its end."""
    second = np.arange(1, frames) >= (frames - 1) / 2  # frames 1 .. frames-1 of a transition: its end label?
    index = np.arange(len(names) - 1)[:, None] + second[None, :]
    return [names[0]] + np.asarray(list(names), dtype=object)[index.ravel()].tolist()


def _blend(m: Motion, starts: np.ndarray, taus: np.ndarray, frames: int, neutral: np.ndarray) -> np.ndarray:
    """Tracks (steps, frames, 68, 3) along the geodesic from motion ``m[0]`` to ``m[1]``."""
    unit = sphere.normalise_point(sphere.geodesic(m.unit[0], m.unit[1], taus))
    amp = (1 - taus) * m.amplitude[0] + taus * m.amplitude[1]
    return play(Motion(unit, amp), frames, starts, neutral)


def _taus(steps: int) -> np.ndarray:
    if steps < 2:
        raise InputError(f"steps must be >= 2, got {steps}")
    return np.linspace(0.0, 1.0, steps)


def interpolate(gen: GeneratorFn, neutral: np.ndarray, a: tuple[str | int, str | int], b: tuple[str | int, str | int],
                seed: int | None, labels: Seq[str], prototypes: np.ndarray, *, steps: int = 5, frames: int = FRAMES,
                latent_dim: int = LATENT_DIM, variety: float = 1.0) -> np.ndarray:
    """Tracks ``(steps, frames, 68, 3)`` mm from transition ``a`` to transition ``b`` (label pairs), same noise.

    Start landmarks are blended linearly between the two pairs' starts.
    """
    taus = _taus(steps)
    ia, ib = label_ids(list(a), labels), label_ids(list(b), labels)
    if len(ia) != 2 or len(ib) != 2:
        raise InputError("interpolate takes two (start, end) label pairs")
    neutral = np.asarray(neutral, dtype=np.float64)
    z = np.repeat(noise(seed, 1, latent_dim=latent_dim, variety=variety), 2, axis=0)
    m = motions(gen, np.asarray([ia[0], ib[0]]), np.asarray([ia[1], ib[1]]), z)
    s0, s1 = (start_landmarks(neutral, int(i), labels, prototypes) for i in (ia[0], ib[0]))
    starts = (1 - taus)[:, None, None] * s0 + taus[:, None, None] * s1
    return _blend(m, starts, taus, frames, neutral)


def interpolate_seeds(gen: GeneratorFn, neutral: np.ndarray, start: str | int, end: str | int, seed_a: int | None,
                      seed_b: int | None, labels: Seq[str], prototypes: np.ndarray, *, steps: int = 5,
                      frames: int = FRAMES, latent_dim: int = LATENT_DIM, variety: float = 1.0) -> np.ndarray:
    """Tracks ``(steps, frames, 68, 3)`` mm of one pair, from the motion of ``seed_a`` to that of ``seed_b``."""
    taus = _taus(steps)
    ids = label_ids([start, end], labels)
    neutral = np.asarray(neutral, dtype=np.float64)
    z = np.concatenate([noise(seed_a, 1, latent_dim=latent_dim, variety=variety),
                        noise(seed_b, 1, latent_dim=latent_dim, variety=variety)])
    m = motions(gen, np.full(2, ids[0]), np.full(2, ids[1]), z)
    s0 = start_landmarks(neutral, int(ids[0]), labels, prototypes)
    return _blend(m, np.broadcast_to(s0, (steps, *s0.shape)), taus, frames, neutral)
