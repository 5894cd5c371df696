"""The unit Hilbert sphere of SRVFs (paper eqs. 3-4 and Sec. 4.1), vectorised over batches.

Points and tangent vectors are SRVF-shaped arrays ``(..., n, k, 3)`` with the L2[0,1] quadrature of
:mod:`facemotion_runtime.srvf`: ``<p, q> = (1/n) sum(p * q)``. A point has ``<p, p> = 1``; a tangent
vector ``v`` at ``p`` has ``<p, v> = 0``. All functions broadcast over leading batch dimensions.

The maps are written so that their limits hold without clipping: the angle is
``atan2(||q - <p,q> p||, <p,q>)`` (accurate near 0 and pi), ``exp`` uses ``sin(t)/t -> 1``, ``log_p(p)``
is 0, and for antipodal ``q = -p``, where every direction is a shortest path, ``log`` picks one fixed
unit direction orthogonal to ``p`` (length pi) instead of returning NaN.
"""

from __future__ import annotations

import numpy as np

_AXES = (-3, -2, -1)


def inner(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """L2[0,1] inner product; shape: the broadcast batch shape."""
    p = np.asarray(p, dtype=np.float64)
    return np.sum(p * q, axis=_AXES) / p.shape[-3]


def norm(v: np.ndarray) -> np.ndarray:
    """L2[0,1] norm."""
    return np.sqrt(np.maximum(inner(v, v), 0.0))


def _b(x: np.ndarray) -> np.ndarray:
    """Batch scalars -> broadcastable against SRVF arrays."""
    return np.asarray(x)[..., None, None, None]


def normalise_point(q: np.ndarray) -> np.ndarray:
    """Scale ``q`` onto the unit sphere (``q`` must be non-zero)."""
    return np.asarray(q, dtype=np.float64) / _b(norm(q))


def to_tangent(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Project ``v`` onto the tangent space at ``p``: ``v - <p, v> p``."""
    return np.asarray(v, dtype=np.float64) - _b(inner(p, v)) * p


def _angle_parts(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = inner(p, q)
    w = np.asarray(q, dtype=np.float64) - _b(c) * p
    s = norm(w)
    return np.arctan2(s, c), w, s


def distance(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Geodesic (arc-length) distance ``d(p, q)`` in ``[0, pi]``."""
    return _angle_parts(p, q)[0]


def exp_map(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``exp_p(v) = cos(|v|) p + sin(|v|) v / |v|`` (eq. 4); ``exp_p(0) = p``."""
    p = np.asarray(p, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    theta = norm(v)
    return _b(np.cos(theta)) * p + _b(np.sinc(theta / np.pi)) * v


def _orthogonal_direction(p: np.ndarray) -> np.ndarray:
    """A fixed unit tangent vector at ``p`` (used only for antipodal ``log``)."""
    shape = p.shape[-3:]
    e = np.cos(np.arange(np.prod(shape), dtype=np.float64)).reshape(shape)
    u = to_tangent(p, np.broadcast_to(e, p.shape))
    bad = norm(u) < 1e-6  # p happens to be parallel to e: use a second fixed vector
    if np.any(bad):
        e2 = np.sin(np.arange(np.prod(shape), dtype=np.float64) + 0.5).reshape(shape)
        u = np.where(_b(bad), to_tangent(p, np.broadcast_to(e2, p.shape)), u)
    return u / _b(norm(u))


def log_map(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``log_p(q) = theta / sin(theta) (q - cos(theta) p)`` (eq. 3), a tangent vector at ``p``.

    ``log_p(p) = 0``. For ``q = -p`` a fixed direction of length pi is returned. Near ``-p`` the
    difference ``w = q - <p,q> p`` is tiny and rounding leaves it a component along ``p`` (up to 40% of
    it 1e-15 from ``-p``), so ``w`` is projected onto the tangent space again and scaled to length theta.
    """
    p = np.asarray(p, dtype=np.float64)
    p, q = np.broadcast_arrays(p, np.asarray(q, dtype=np.float64))
    theta, w, s = _angle_parts(p, q)
    w = to_tangent(p, w)
    n = norm(w)
    v = _b(np.divide(theta, n, out=np.zeros_like(theta), where=n > 0)) * w
    antipodal = ((s <= 1e-15) | (n <= 1e-15)) & (theta > np.pi / 2)
    if np.any(antipodal):
        v = np.where(_b(antipodal), np.pi * _orthogonal_direction(p), v)
    return v


def geodesic(p: np.ndarray, q: np.ndarray, tau: np.ndarray | float) -> np.ndarray:
    """Points ``psi(tau) = exp_p(tau log_p(q))`` of the geodesic from ``p`` (tau=0) to ``q`` (tau=1).

    ``tau`` may be an array: the result then has ``tau.shape`` prepended to the batch shape.
    """
    v = log_map(p, q)
    tau = np.asarray(tau, dtype=np.float64)
    return exp_map(p, _b(tau.reshape(tau.shape + (1,) * (v.ndim - 3))) * v)


def karcher_mean(qs: np.ndarray, tol: float = 1e-10, max_iter: int = 200) -> np.ndarray:
    """Karcher (Frechet) mean of unit SRVFs ``(m, n, k, 3)`` by Riemannian gradient descent.

    Starts from the projected extrinsic mean and repeats ``mu <- exp_mu(mean_i log_mu(q_i))`` until the
    mean tangent vector is shorter than ``tol``. Returns a unit SRVF ``(n, k, 3)``.
    """
    qs = np.asarray(qs, dtype=np.float64)
    if qs.ndim != 4 or len(qs) == 0:
        raise ValueError(f"karcher_mean needs a non-empty batch (m, n, k, 3), got {qs.shape}")
    mean = qs.mean(axis=0)
    mu = normalise_point(mean) if norm(mean) > 1e-8 else qs[0]
    for _ in range(max_iter):
        step = log_map(mu, qs).mean(axis=0)
        mu = normalise_point(exp_map(mu, step))
        if norm(step) < tol:
            break
    return mu
