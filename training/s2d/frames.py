"""Stacked frames of a :class:`~training.data.dataset.FaceData` as the arrays S2D models consume.

All arrays are float32 millimetres. ``dense`` (F, N, 3) is each frame minus its subject's neutral,
``landmark`` (F, 68, 3) the same at the 68 landmark vertices, ``subject`` (F,) the index of each
frame's subject into ``subjects`` / ``neutrals`` (S, N, 3). Neutrals are stored once per subject,
not per frame, so ICT-sized sets stay in memory.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from training.data.dataset import FaceData


@dataclass
class FrameSet:
    dense: np.ndarray
    landmark: np.ndarray
    subject: np.ndarray
    neutrals: np.ndarray
    subjects: list[str]
    landmarks: np.ndarray  # (68,) vertex indices

    def __len__(self) -> int:
        return len(self.dense)

    def neutral_of(self, index: np.ndarray | slice) -> np.ndarray:
        """Neutrals (B, N, 3) of the frames ``index``."""
        return self.neutrals[self.subject[index]]

    def subset(self, index: np.ndarray) -> FrameSet:
        return FrameSet(self.dense[index], self.landmark[index], self.subject[index], self.neutrals,
                        self.subjects, self.landmarks)


def frame_set(data: FaceData) -> FrameSet:
    """All frames of ``data`` (every take kind) stacked."""
    subjects = data.subjects
    index = {s: i for i, s in enumerate(subjects)}
    n = data.num_vertices
    if not data.takes:
        dense = np.zeros((0, n, 3), np.float32)
        sub = np.zeros(0, np.int64)
    else:
        dense = np.concatenate([np.asarray(t.vertices, np.float32) - data.neutrals[t.subject][None]
                                for t in data.takes]).astype(np.float32, copy=False)
        sub = np.concatenate([np.full(len(t.vertices), index[t.subject]) for t in data.takes])
    lm = np.asarray(data.landmarks, np.int64)
    neutrals = np.stack([np.asarray(data.neutrals[s], np.float32) for s in subjects])
    return FrameSet(dense, dense[:, lm].copy(), sub.astype(np.int64), neutrals, subjects, lm)


def split_takes(data: FaceData, fraction: float = 0.15, seed: int = 0) -> tuple[FaceData, FaceData]:
    """(fit, validation): a random ``fraction`` of the takes (at least one) held out for validation."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(data.takes))
    n_val = max(1, int(round(fraction * len(order)))) if len(order) > 1 else 0
    val_idx = set(order[:n_val].tolist())
    fit = [t for i, t in enumerate(data.takes) if i not in val_idx]
    val = [t for i, t in enumerate(data.takes) if i in val_idx]
    make = lambda takes: FaceData(data.faces, data.landmarks, data.neutrals, takes, data.units,  # noqa: E731
                                  data.source)
    return make(fit), make(val)


_CACHE: list[tuple[list, FrameSet]] = []


def cached_frame_set(data: FaceData, size: int = 3) -> FrameSet:
    """:func:`frame_set`, re-used while the same Take objects are asked for again (the baselines of one
    split share their training frames; the ``size`` most recent sets are kept)."""
    for takes, fs in _CACHE:
        if len(takes) == len(data.takes) and all(a is b for a, b in zip(takes, data.takes)):
            return fs
    fs = frame_set(data)
    _CACHE.insert(0, (list(data.takes), fs))
    del _CACHE[size:]
    return fs
