"""Per-vertex Euclidean error statistics (mm), pooled over test frames, vertices and folds.

:class:`ErrorStats` accumulates, batch by batch, the sum / sum of squares / count of the per-vertex
errors ``||pred - gt||`` (mean ± std over all frames x vertices, as the paper reports), a histogram
for the cumulative error curves (Fig. 4; 0-40 mm in 0.02 mm bins plus an overflow bin) and the mean
error per vertex (heat maps, Fig. 5).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EDGES = np.linspace(0.0, 40.0, 2001)


@dataclass
class ErrorStats:
    num_vertices: int
    total: float = 0.0
    total_sq: float = 0.0
    count: int = 0
    hist: np.ndarray = field(default_factory=lambda: np.zeros(len(EDGES), np.int64))  # last: overflow
    vertex_sum: np.ndarray | None = None
    frames: int = 0

    def add(self, pred: np.ndarray, gt: np.ndarray) -> ErrorStats:
        """Add a batch of predicted / true displacements (B, N, 3) mm."""
        d = np.asarray(pred, np.float32) - np.asarray(gt, np.float32)
        e = np.sqrt((d * d).sum(-1)).astype(np.float64)  # (B, N)
        self.total += float(e.sum())
        self.total_sq += float((e * e).sum())
        self.count += int(e.size)
        idx = np.minimum(np.searchsorted(EDGES, e.reshape(-1), side="right") - 1, len(EDGES) - 1)
        self.hist += np.bincount(idx, minlength=len(EDGES)).astype(np.int64)
        vs = e.sum(0)
        self.vertex_sum = vs if self.vertex_sum is None else self.vertex_sum + vs
        self.frames += len(e)
        return self

    def merge(self, other: ErrorStats) -> ErrorStats:
        out = ErrorStats(self.num_vertices, self.total + other.total, self.total_sq + other.total_sq,
                         self.count + other.count, self.hist + other.hist, None, self.frames + other.frames)
        sums = [v for v in (self.vertex_sum, other.vertex_sum) if v is not None]
        out.vertex_sum = sum(sums) if sums else None
        return out

    @property
    def mean(self) -> float:
        return self.total / max(self.count, 1)

    @property
    def std(self) -> float:
        m = self.mean
        return float(np.sqrt(max(self.total_sq / max(self.count, 1) - m * m, 0.0)))

    def vertex_mean(self) -> np.ndarray:
        """Mean error per vertex (N,) over the frames seen."""
        if self.vertex_sum is None:
            return np.zeros(self.num_vertices)
        return self.vertex_sum / max(self.frames, 1)

    def cumulative(self) -> tuple[np.ndarray, np.ndarray]:
        """(error thresholds mm, fraction of vertex errors below each)."""
        frac = np.cumsum(self.hist[:-1]) / max(self.count, 1)
        return EDGES[1:], frac

    def summary(self) -> dict[str, float]:
        return {"mean_mm": round(self.mean, 4), "std_mm": round(self.std, 4), "frames": int(self.frames)}


def evaluate_method(method, fs, batch: int = 64) -> ErrorStats:
    """Errors of ``method.predict(lm_disp, neutrals)`` on a :class:`~training.s2d.frames.FrameSet`."""
    stats = ErrorStats(fs.neutrals.shape[1])
    for a in range(0, len(fs), batch):
        sl = slice(a, a + batch)
        pred = method.predict(fs.landmark[sl], fs.neutral_of(sl))
        stats.add(pred, fs.dense[sl])
    return stats
