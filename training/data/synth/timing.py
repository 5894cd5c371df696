"""Expression timing: neutral lead-in, onset, apex hold, offset, neutral tail (frames, eased).

An envelope maps (fractional) frame times to [0, 1]: 0 during the lead-in and tail, rising over the onset
with an ease curve, 1 during the hold, falling over the offset. Evaluating it at ``t - lag`` per shape lets
shapes of one expression start a few frames apart (brows before the mouth) while the sequence still starts
and ends at neutral. Sequence lengths are kept in [60, 140] frames; the apex is the middle of the hold.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_FRAMES, MAX_FRAMES = 60, 140
MAX_LAG = 2.0  # frames; smaller than the shortest lead-in/tail and half the shortest hold


def ease(x: np.ndarray, kind: str = "smoothstep") -> np.ndarray:
    """An ease-in-out curve on [0, 1] (clipped outside): ``smoothstep``, ``cosine`` or ``smootherstep``."""
    x = np.clip(x, 0.0, 1.0)
    if kind == "smoothstep":
        return x * x * (3 - 2 * x)
    if kind == "cosine":
        return 0.5 - 0.5 * np.cos(np.pi * x)
    if kind == "smootherstep":
        return x * x * x * (x * (6 * x - 15) + 10)
    raise ValueError(f"unknown ease {kind!r}; use smoothstep, cosine or smootherstep")


EASES = ("smoothstep", "cosine", "smootherstep")


@dataclass(frozen=True)
class Timing:
    """Phase lengths in frames; ``num_frames`` and ``apex`` follow from them."""

    lead: float
    onset: float
    hold: float
    offset: float
    tail: float

    @property
    def num_frames(self) -> int:
        return int(round(self.lead + self.onset + self.hold + self.offset + self.tail))

    @property
    def apex(self) -> int:
        return int(round(self.lead + self.onset + 0.5 * self.hold))

    @property
    def hold_window(self) -> tuple[float, float]:
        start = self.lead + self.onset
        return start, start + self.hold


def sample_timing(rng: np.random.Generator, speed: float) -> Timing:
    """A random timing for a subject of relative ``speed`` (1 = average, >1 faster), 60-140 frames."""
    lead, tail = rng.uniform(6, 14, size=2)
    onset = 24.0 / speed * rng.uniform(0.8, 1.25)
    offset = 30.0 / speed * rng.uniform(0.8, 1.25)
    hold = rng.uniform(12, 40)
    total = lead + onset + hold + offset + tail
    hold += np.clip(total, MIN_FRAMES + 0.5, MAX_FRAMES - 0.5) - total  # lengths fixed through the hold
    return Timing(float(lead), float(onset), float(max(hold, 2 * MAX_LAG + 2)), float(offset), float(tail))


def envelope(t: np.ndarray, timing: Timing, kind: str = "smoothstep") -> np.ndarray:
    """Activation in [0, 1] at frame times ``t`` (any shape)."""
    t = np.asarray(t, dtype=np.float64)
    rise = ease((t - timing.lead) / timing.onset, kind)
    fall = ease((t - timing.lead - timing.onset - timing.hold) / timing.offset, kind)
    return rise * (1.0 - fall)


def transition_length(rng: np.random.Generator, speed: float) -> int:
    """Frames of an apex-to-apex transition: about 30, shorter for fast subjects (20-45)."""
    return int(np.clip(round(30.0 / speed * rng.uniform(0.85, 1.15)), 20, 45))
