"""Held-out synthetic frames whose true rig weights are known (for scoring decoders and ARKit weights).

:func:`heldout_frames` synthesises new subjects (a seed the shipped models never saw) with the same
recipes and timing as :func:`~.generate.synthesise` and keeps, per frame, the rig weights (S,) in the
rig's shape order, the clean vertices (no sensor noise: the truth to score against) and the subject's
neutral. Frames are float32 mm; every ``frame_step``-th frame of each take.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from ..recipes import Recipe
from ..rig import Rig
from .generate import Synthesiser

HELDOUT_SEED = 1000


@dataclass
class HeldOut:
    """``dense`` (F, N, 3) clean displacement from the subject's neutral, ``weights`` (F, S) rig weights."""

    dense: np.ndarray
    landmark: np.ndarray  # (F, 68, 3)
    weights: np.ndarray
    shape_names: list[str]
    subject: np.ndarray  # (F,) index into neutrals
    neutrals: np.ndarray  # (subjects, N, 3)
    labels: list[str]
    landmarks: np.ndarray  # (68,) vertex indices
    seed: int

    def __len__(self) -> int:
        return len(self.dense)


def heldout_frames(rig: Rig, labels: list[str], recipes: dict[str, Recipe], subjects: int = 4,
                   seed: int = HELDOUT_SEED, frame_step: int = 6) -> HeldOut:
    """Every ``frame_step``-th frame of ``subjects`` new subjects x ``labels`` takes, with their weights."""
    synth = Synthesiser(rig, seed=seed)
    subs = synth.subjects(subjects)
    dense, weights, who, names = [], [], [], []
    with threadpool_limits(1, user_api="blas"):
        for k, sub in enumerate(subs):
            neutral = synth.neutral(sub)
            for label in labels:
                w, _, _ = synth.take_weights(sub, label, recipes[label], frame_step)
                dense.append((synth.pose(sub, w, None) - neutral[None]).astype(np.float32))
                weights.append(w)
                who += [k] * len(w)
                names += [label] * len(w)
    d = np.concatenate(dense)
    lm = np.asarray(rig.landmarks, np.int64)
    return HeldOut(d, d[:, lm].copy(), np.concatenate(weights), list(rig.shape_names), np.asarray(who),
                   np.stack([synth.neutral(s) for s in subs]).astype(np.float32), names, lm, seed)
