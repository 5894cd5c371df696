"""What real data and a perfect generator score on the Motion3DGAN metrics (data only, no generator).

Per evaluation pair ``a -> b`` (displacement tracks in normalised units, distances x ``scale`` = mm):

* **Real spread** (``specificity_real``, the denominator of ``specificity_ratio``): each held-out
  transition against its nearest *other* real transition of the pair, training and held-out (many
  candidates, each on its own subject's face).
* **Training replay** (``specificity_training_replay``): each *training* transition of the pair scored
  exactly as a generated sample is, against its nearest held-out transition of the pair (the same
  ~3 candidates, same frames and units). It is what the specificity metric gives a perfect generator
  that replays the training transitions; ``specificity_ratio`` can not be expected below its ratio to the
  real spread.
* **Frame-0 floor** (``specificity_frame0_floor``): every generated sample starts on the start label's
  prototype on the reference face (:func:`facemotion_runtime.compose.start_landmarks`); its distance to
  the nearest held-out start of the pair is the least any such sample can score at frame 0.
* **Real diversity**: mean pairwise distance of all real transitions of the pair (all subjects).
"""

from __future__ import annotations

import numpy as np
from facemotion_runtime.compose import start_landmarks

from . import metrics
from .evaldata import EvalData, displacements


def _mean_curve(curves: list[np.ndarray]) -> list[float] | None:
    return np.mean(curves, axis=0).tolist() if curves else None


def pair_baselines(data: EvalData, pairs: list[tuple[int, int]], scale: float) -> dict:
    """The real spread, training-replay and frame-0 floor curves (mean over pairs, mm) and the real diversity."""
    labels, protos, ref = data.train.labels, data.train.prototypes, data.reference
    test_disp, train_disp = displacements(data.test), displacements(data.train)
    all_disp = np.concatenate([train_disp, test_disp])
    all_start = np.concatenate([data.train.start, data.test.start])
    all_end = np.concatenate([data.train.end, data.test.end])
    real, replay, floor, div_real, skipped = [], [], [], [], 0
    for a, b in pairs:
        div_real.append(metrics.mean_pairwise(all_disp[(all_start == a) & (all_end == b)]) * scale)
        held = test_disp[(data.test.start == a) & (data.test.end == b)]
        pair_train = train_disp[(data.train.start == a) & (data.train.end == b)]
        others = np.concatenate([pair_train, held])
        skipped += len(held) == 0
        if len(held) and len(others) > 1:
            d = metrics.frame_distances(held, others)
            tot, r = d.mean(-1), np.arange(len(held))
            tot[r, len(pair_train) + r] = np.inf  # not its own neighbour
            real.append(d[r, np.argmin(tot, 1)].mean(axis=0) * scale)
        if len(held) and len(pair_train):
            replay.append(metrics.nearest_curves(pair_train, held).mean(axis=0) * scale)
            start = start_landmarks(ref, a, labels, protos) - ref  # frame 0 of every generated sample
            floor.append(float(np.linalg.norm(held[:, 0] - start, axis=-1).mean(-1).min()) * scale)
    replay_curve = _mean_curve(replay)
    return {"specificity_real_curve": _mean_curve(real), "specificity_training_replay_curve": replay_curve,
            "specificity_training_replay_mm": float(np.mean(replay_curve)) if replay_curve else float("nan"),
            "specificity_frame0_floor_mm": float(np.mean(floor)) if floor else float("nan"),
            "diversity_real_mm": float(np.nanmean(div_real)), "pairs_without_held_out": int(skipped),
            "replay_pairs": len(replay)}
