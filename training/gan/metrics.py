"""Motion3DGAN evaluation metrics (paper Sec. 4.3) on landmark tracks.

All tracks are ``(n, T, 68, 3)`` *displacements from the neutral* in normalised units (the subject's, or
for generated motions the reference face's); distances are multiplied by ``scale_mm`` (the mean neutral
Frobenius scale) to read in millimetres on a reference face. The per-frame distance of two tracks is the
mean over landmarks of the Euclidean distance at that frame.
"""

from __future__ import annotations

import numpy as np
from sklearn.ensemble import RandomForestClassifier


def frame_distances(a: np.ndarray, b: np.ndarray, chunk: int = 64) -> np.ndarray:
    """Per-frame distances ``(n, m, T)`` between every track of ``a`` (n, T, k, 3) and of ``b`` (m, T, k, 3)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    out = np.empty((len(a), len(b), a.shape[1]))
    for i in range(0, len(a), chunk):
        out[i:i + chunk] = np.linalg.norm(a[i:i + chunk, None] - b[None], axis=-1).mean(axis=-1)
    return out


def nearest_curves(a: np.ndarray, pool: np.ndarray, exclude_self: bool = False) -> np.ndarray:
    """Per-frame distance ``(n, T)`` of each track of ``a`` to its nearest track of ``pool`` (by mean over frames).

    ``exclude_self``: ``a`` is ``pool`` and a track may not be its own neighbour.
    """
    d = frame_distances(a, pool)
    total = d.mean(axis=-1)
    if exclude_self:
        np.fill_diagonal(total, np.inf)
    j = np.argmin(total, axis=1)
    return d[np.arange(len(a)), j]


def mean_pairwise(tracks: np.ndarray) -> float:
    """Mean over all pairs (i != j) of the frame-averaged distance; NaN for fewer than 2 tracks."""
    n = len(tracks)
    if n < 2:
        return float("nan")
    d = frame_distances(tracks, tracks).mean(axis=-1)
    return float(d.sum() / (n * (n - 1)))


def pair_classes(start: np.ndarray, end: np.ndarray, num_labels: int) -> np.ndarray:
    """Class id of each (start, end) pair: ``start * L + end``."""
    return np.asarray(start, np.int64) * num_labels + np.asarray(end, np.int64)


def track_features(disp: np.ndarray, frame_step: int = 3) -> np.ndarray:
    """Classifier features: every ``frame_step``-th frame (and the last) of the displacement track, flattened."""
    t = disp.shape[1]
    frames = sorted(set(range(0, t, frame_step)) | {t - 1})
    return np.asarray(disp, np.float32)[:, frames].reshape(len(disp), -1)


def fit_classifier(disp: np.ndarray, classes: np.ndarray, seed: int = 0, trees: int = 200) -> RandomForestClassifier:
    """A random forest on the flattened displacement tracks of the real training transitions."""
    rf = RandomForestClassifier(n_estimators=trees, random_state=seed, n_jobs=1)
    rf.fit(track_features(disp), classes)
    return rf
