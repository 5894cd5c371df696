"""Drift statistics of composed sequences (issue 14, goal 2) that do not hinge on which labels come first or last.

``composed_ratio_10`` (error of the last transition / of the first) compares two different label pairs,
so one hard pair at either end moves it. Two statements that do not:

* **Trend**: the least-squares slope of the per-transition error against the transition index, as a
  fraction of the mean error per transition (0: flat), and the mean of the last three transitions over
  the first three.
* **Composed vs alone**: every transition of a sequence is also played *alone* from its ground-truth start
  (same subject, same label pair, same noise, same composition settings; :func:`standalone_error`), so the
  label pair's own difficulty divides out: ``composed / alone`` per transition is 1 for the first
  transition (both start on the ground truth) and, without drift, flat over the later ones (each starts on
  a generated end, one transition's miss). ``composed_ratio_10_vs_alone`` is the last transition's ratio
  over the first's, the label-matched reading of ``composed_ratio_10``; ``last_to_second_vs_alone`` the last
  over the second's (both start on a generated end: what accumulates beyond one transition's miss).
"""

from __future__ import annotations

import numpy as np
from facemotion_runtime.compose import GeneratorFn, noise, transition

from .evaldata import FRAMES, Composed


def standalone_error(gen: GeneratorFn, composed: list[Composed], labels: list[str], prototypes: np.ndarray, seed: int,
                     samples: int, scale: float, anchor_apex: bool = True) -> np.ndarray:
    """Per-frame error (mm, ``1 + 29 k`` frames) of each transition played alone from its ground-truth start.

    The noise of sequence ``j`` is that of ``compose(..., seed + j, count=samples)`` (transition ``i`` gets its
    row ``i``), as in :func:`training.gan.evaluate.composed_error`; mean over sequences and samples.
    """
    step = FRAMES - 1
    curves = []
    for j, c in enumerate(composed):
        k = len(c.labels) - 1
        z = noise(seed + j, samples, k)
        parts = [np.zeros(1)]  # frame 0 is the ground truth
        for i in range(k):
            gt = c.track[step * i: step * (i + 1) + 1]
            tr = transition(gen, c.neutral, c.labels[i], c.labels[i + 1], None, labels, prototypes, count=samples,
                            start=gt[0], z=z[:, i:i + 1], anchor_apex=anchor_apex)
            parts.append((np.linalg.norm(tr - gt, axis=-1).mean(axis=(0, 2)) * scale)[1:])
        curves.append(np.concatenate(parts))
    return np.mean(curves, axis=0)


def relative_slope(errors: list[float] | np.ndarray) -> float:
    """Least-squares slope of ``errors`` against their index, divided by their mean (fraction per transition)."""
    e = np.asarray(errors, np.float64)
    if len(e) < 2:
        return float("nan")
    return float(np.polyfit(np.arange(len(e)), e, 1)[0] / e.mean())


def drift_stats(composed: list[float], alone: list[float] | None = None) -> dict:
    """The trend and composed-vs-alone numbers of one composed error-by-transition list (module docstring)."""
    c = np.asarray(composed, np.float64)
    n = min(3, len(c) // 2)
    out = {"slope_per_transition": relative_slope(c),
           "last3_to_first3": float(c[-n:].mean() / c[:n].mean()) if n else float("nan")}
    if alone is not None:
        ratio = c / np.asarray(alone, np.float64)
        out.update(composed_to_alone=ratio.tolist(), ratio_vs_alone=float(ratio[-1] / ratio[0]),
                   last_to_second_vs_alone=float(ratio[-1] / ratio[1]) if len(ratio) > 2 else float("nan"),
                   composed_to_alone_slope_after_first=relative_slope(ratio[1:]))
    return out
