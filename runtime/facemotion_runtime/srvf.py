"""Square-Root Velocity Functions of landmark motions (paper Sec. 3.1, eqs. 1 and 7).

Conventions
-----------
* A *track* is an array ``(..., T, k, 3)``: T frames of k 3D landmarks. The curve is
  ``alpha: [0, 1] -> R^{3k}`` sampled at ``t_i = i / (T - 1)``; one frame is one point of ``R^{3k}``.
* The velocity is the forward difference on each of the ``n = T - 1`` intervals,
  ``v_i = (alpha_{i+1} - alpha_i) * n``, constant on the interval. The SRVF
  ``q_i = v_i / sqrt(||v_i||)`` (norm over all 3k coordinates; ``q_i = 0`` where ``v_i = 0``) therefore
  has **n = T - 1 samples**, shape ``(..., T-1, k, 3)``.
* Integration (eq. 7) uses the same rule, ``alpha_{i+1} = alpha_i + ||q_i|| q_i / n``, so
  ``curve_from_srvf(srvf(alpha), alpha[0])`` gives back ``alpha`` to float precision.
* The L2[0,1] inner product of two SRVFs is ``(1/n) * sum(q1 * q2)``. With it
  ``||q||^2 = sum_i ||alpha_{i+1} - alpha_i||``: the squared SRVF norm *is the curve length*.

Amplitude
---------
The paper scales every curve to unit length (a point of the unit Hilbert sphere) and loses the size
of the motion; its code then multiplies by a hand-set "intensity". facemotion keeps the size instead:
a motion is ``(unit SRVF q_hat, amplitude L)`` with ``L`` the curve length (``q = sqrt(L) q_hat``).
:func:`to_unit` splits a SRVF into the two and :func:`from_unit` joins them back. A motion of zero
length has ``q_hat = 0`` and ``L = 0``.
"""

from __future__ import annotations

import numpy as np

_TINY = 1e-300


def _frame_norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm of each frame over its (k, 3) coordinates, keeping dims."""
    return np.sqrt(np.sum(x * x, axis=(-2, -1), keepdims=True))


def srvf(track: np.ndarray) -> np.ndarray:
    """SRVF ``(..., T-1, k, 3)`` of a track ``(..., T, k, 3)`` with ``T >= 2``."""
    a = np.asarray(track, dtype=np.float64)
    if a.ndim < 3 or a.shape[-3] < 2:
        raise ValueError(f"a track needs shape (..., T>=2, k, 3), got {a.shape}")
    n = a.shape[-3] - 1
    v = np.diff(a, axis=-3) * n
    speed = _frame_norm(v)
    root = np.sqrt(speed)
    return np.divide(v, root, out=np.zeros_like(v), where=root > 0)


def curve_from_srvf(q: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Integrate a SRVF ``(..., n, k, 3)`` from ``start`` ``(..., k, 3)`` into a track ``(..., n+1, k, 3)``.

    ``alpha(t) = alpha(0) + int_0^t ||q(s)|| q(s) ds`` (eq. 7) with the rectangle rule of :func:`srvf`.
    ``start`` broadcasts against the batch dimensions of ``q``.
    """
    q = np.asarray(q, dtype=np.float64)
    n = q.shape[-3]
    steps = _frame_norm(q) * q / n
    start = np.broadcast_to(np.asarray(start, dtype=np.float64), q.shape[:-3] + q.shape[-2:])
    track = np.concatenate([start[..., None, :, :], steps], axis=-3)
    return np.cumsum(track, axis=-3)


def curve_length(q: np.ndarray) -> np.ndarray:
    """Length of the curve of a SRVF: its squared L2[0,1] norm. Shape: the batch shape of ``q``."""
    q = np.asarray(q, dtype=np.float64)
    return np.sum(q * q, axis=(-3, -2, -1)) / q.shape[-3]


def to_unit(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split a SRVF into a unit SRVF (on the Hilbert sphere) and its amplitude (the curve length)."""
    q = np.asarray(q, dtype=np.float64)
    length = curve_length(q)
    norm = np.sqrt(length)[..., None, None, None]
    unit = np.divide(q, norm, out=np.zeros_like(q), where=norm > _TINY)
    return unit, length


def from_unit(unit: np.ndarray, amplitude: np.ndarray | float) -> np.ndarray:
    """Join a unit SRVF and an amplitude (curve length >= 0) into a SRVF."""
    amp = np.asarray(amplitude, dtype=np.float64)
    if np.any(amp < 0):
        raise ValueError("an amplitude is a curve length and cannot be negative")
    return np.asarray(unit, dtype=np.float64) * np.sqrt(amp)[..., None, None, None]


def resample_track(track: np.ndarray, frames: int) -> np.ndarray:
    """Re-sample a track ``(..., T, k, 3)`` to ``frames`` frames, linearly in time.

    The track is piecewise linear under the SRVF rule above, so this walks the same path.
    """
    a = np.asarray(track, dtype=np.float64)
    T = a.shape[-3]
    if frames < 2:
        raise ValueError("a track needs at least 2 frames")
    pos = np.linspace(0.0, T - 1, frames)
    lo = np.minimum(np.floor(pos).astype(np.int64), T - 2)
    w = (pos - lo)[:, None, None]
    return np.take(a, lo, axis=-3) * (1.0 - w) + np.take(a, lo + 1, axis=-3) * w


def resample_srvf(q: np.ndarray, samples: int) -> np.ndarray:
    """Re-sample a SRVF ``(..., n, k, 3)`` to ``samples`` samples (a track of ``samples + 1`` frames).

    Integrates from the origin, re-samples the curve in time and re-encodes it.
    """
    q = np.asarray(q, dtype=np.float64)
    origin = np.zeros(q.shape[-2:])
    return srvf(resample_track(curve_from_srvf(q, origin), samples + 1))
