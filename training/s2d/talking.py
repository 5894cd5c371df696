"""Table 2 (transfer): a talking-like track carried from one subject to others through landmarks.

A smooth speech-like weight track (:func:`talking_weights`: ``jawOpen`` syllables at ~4 Hz, with
``mouthFunnel`` / ``mouthPucker`` rounding and ``mouthPress`` / ``mouthClose`` closures between words)
is posed on a *source* subject with the synthesiser (rig deltas + deformation transfer, no noise). Its
landmark displacements (T, 68, 3) mm are applied to each *target* subject's neutral landmarks and
decoded on the target; the ground truth is the same weights posed on the target by the synthesiser.
:func:`transfer_set` returns that as a :class:`FrameSet` (``landmark`` = the source's, ``dense`` = the
target's truth), so :func:`training.s2d.metrics.evaluate_method` scores it like any test set.
Subjects are the synthesiser's (same seed = same identity space as the presets), indices chosen
beyond the preset subjects, so every subject is unseen by the models.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from training.data.recipes import resolve
from training.data.rig import Rig

from .frames import FrameSet

TALK_SHAPES = ("jawOpen", "mouthFunnel", "mouthPucker", "mouthPress", "mouthClose")


def talking_weights(rig: Rig, frames: int = 120, fps: float = 30.0, seed: int = 0) -> np.ndarray:
    """Weights (T, S) in ``rig.shape_names`` order of a speech-like track (only :data:`TALK_SHAPES`)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    rate = rng.uniform(3.5, 4.5)  # syllables per second
    phase = rng.uniform(0, 2 * np.pi)
    syll = np.clip(np.sin(2 * np.pi * rate * t + phase), 0, None) ** 1.5
    word = gaussian_filter1d((rng.uniform(size=frames) > 0.35).astype(float), fps * 0.12)  # voiced spans
    amp = gaussian_filter1d(rng.uniform(0.2, 0.6, frames), fps * 0.15)
    jaw = syll * word * amp
    rounding = gaussian_filter1d(rng.normal(size=frames), fps * 0.2)
    rounding = np.clip(rounding / max(np.abs(rounding).max(), 1e-9), 0, None)
    closure = np.clip(1.0 - 3.0 * word, 0, None)
    named = {"jawOpen": np.clip(jaw, 0, 1), "mouthFunnel": 0.6 * rounding * word,
             "mouthPucker": 0.7 * rounding * (1 - word), "mouthPress": 0.5 * closure,
             "mouthClose": 0.4 * closure * (jaw > 0.05)}
    w = np.zeros((frames, len(rig.shape_names)))
    for name, track in named.items():
        for shape in resolve(rig, name):
            w[:, rig.shape_index(shape)] = np.clip(track, 0, 1)
    if not w.any():
        raise ValueError(f"rig '{rig.name}' has none of the talking shapes {TALK_SHAPES}")
    return w


def transfer_set(rig: Rig, source: int = 900, targets: tuple[int, ...] = tuple(range(901, 909)),
                 seed: int = 0, frames: int = 120, track_seed: int = 0) -> FrameSet:
    """The talking track of subject ``source`` carried to each target (see the module docstring)."""
    from training.data.synth.generate import Synthesiser

    synth = Synthesiser(rig, seed=seed)
    weights = talking_weights(rig, frames, seed=track_seed)
    lm = np.asarray(rig.landmarks, np.int64)
    src = synth.subjects([source])[0]
    src_neutral = synth.neutral(src)
    src_lm = (synth.pose(src, weights, None)[:, lm] - src_neutral[None, lm]).astype(np.float32)
    subs = synth.subjects(list(targets))
    dense, neutrals = [], []
    for sub in subs:
        neutral = synth.neutral(sub).astype(np.float32)
        dense.append(synth.pose(sub, weights, None) - neutral[None])
        neutrals.append(neutral)
    dense_arr = np.concatenate(dense).astype(np.float32)
    landmark = np.tile(src_lm, (len(subs), 1, 1))
    subject = np.repeat(np.arange(len(subs)), frames)
    return FrameSet(dense_arr, landmark, subject, np.stack(neutrals), [s.name for s in subs], lm)
