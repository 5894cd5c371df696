"""Size and rate bounds, checked before any work so that a request too large fails at once with a reason.

* ``frames`` per transition: 2 .. :data:`MAX_FRAMES_PER_TRANSITION` (a transition re-samples one motion;
  10,000 frames is over five minutes at 30 fps).
* total frames of one sequence: at most :data:`MAX_FRAMES`. The landmark track (68 x 3 float64 a frame)
  is held in memory while the frames stream out, and glTF key times are float32: with at most 10**6
  frames and ``fps`` in :data:`FPS_RANGE` consecutive key times stay distinct (their ratio differs from 1
  by at least 1e-6, eight times float32's resolution).
* ``fps``: a finite number in :data:`FPS_RANGE`.
* memory: a result held in memory (``generate``, ``transfer``) must fit in the memory available now
  (``MemAvailable`` of ``/proc/meminfo``; not checked where that is unknown, nor for results under
  :data:`UNCHECKED_BYTES`); the streaming calls
  (``generate_to``, ``transfer_to``) hold one chunk.

Output formats bound their own sizes (a ``.glb`` must stay under its 4 GiB format limit):
:mod:`facemotion_runtime.writers`.
"""

from __future__ import annotations

import math

from .errors import InputError

MAX_FRAMES_PER_TRANSITION = 10_000
MAX_FRAMES = 1_000_000
FPS_RANGE = (0.01, 1000.0)
GIB = float(1 << 30)
UNCHECKED_BYTES = 32 << 20  # smaller results are not checked against the available memory


def check_fps(fps: float) -> float:
    """``fps`` as a float if it is finite and within :data:`FPS_RANGE`, else :class:`InputError`."""
    try:
        value = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"fps must be a number, got {fps!r}") from None
    lo, hi = FPS_RANGE
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InputError(f"fps must be a finite number from {lo:g} to {hi:g}, got {fps!r}")
    return value


def check_frames(transitions: int, frames: int) -> int:
    """The total frame count ``transitions * (frames - 1) + 1``, after checking both bounds."""
    frames = int(frames)
    if frames < 2:
        raise InputError(f"frames per transition must be >= 2, got {frames}")
    if frames > MAX_FRAMES_PER_TRANSITION:
        raise InputError(f"frames per transition must be at most {MAX_FRAMES_PER_TRANSITION:,}, got {frames:,}; "
                         "a transition is one motion re-sampled, so use more labels for a longer animation")
    total = transitions * (frames - 1) + 1
    check_total(total)
    return total


def check_total(total: int) -> int:
    """``total`` frames if at most :data:`MAX_FRAMES`, else :class:`InputError`."""
    if total > MAX_FRAMES:
        raise InputError(f"{total:,} frames asked for; a sequence holds at most {MAX_FRAMES:,} frames "
                         "(its landmark track is held in memory); split it into several outputs")
    return int(total)


def available_memory() -> int | None:
    """Bytes of memory available now (Linux ``MemAvailable``), or None where unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_memory(nbytes: int, what: str, hint: str) -> None:
    """Refuse (:class:`InputError`) to hold ``nbytes`` in memory when more than is available.

    Requests under :data:`UNCHECKED_BYTES` are not checked: reading ``/proc/meminfo`` costs about 0.2 ms, a
    few percent of one short transition, and so little memory is never the reason a call fails.
    """
    if nbytes < UNCHECKED_BYTES:
        return
    free = available_memory()
    if free is not None and nbytes > free:
        raise InputError(f"{what} would need {nbytes / GIB:.1f} GiB of memory, more than the "
                         f"{free / GIB:.1f} GiB available; {hint}")
