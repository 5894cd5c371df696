"""Torch twin of :mod:`facemotion_runtime.sphere` (autograd- and ONNX-friendly).

Same conventions as the numpy version: points and tangent vectors are SRVF-shaped tensors
``(..., n, k, 3)`` (or ``(..., n, d)`` with ``d = 3k`` when ``dims=2``), the L2[0,1] inner product is
``<p, q> = (1/n) sum(p * q)`` over the ``n`` time samples, and the limits hold without clipping:
``exp_p(0) = p`` (``sin(t)/t -> 1``), ``log_p(p) = 0``, angles via ``atan2``, and antipodal ``log``
picks the same fixed orthogonal direction (length pi) as numpy.

Differences from numpy, all for autograd: norms are ``sqrt(x + 1e-30)`` so the gradient at 0 is finite,
``sin(t)/t`` is a Taylor series below ``1e-4`` (no ``torch.sinc``, which ONNX opset 17 lacks), and
every division guards its zero branch so ``torch.where`` never back-propagates a NaN.
"""

from __future__ import annotations

import torch

_EPS = 1e-30
_SMALL = 1e-4


def _axes(x: torch.Tensor, dims: int) -> tuple[int, ...]:
    return tuple(range(-dims, 0))


def inner(p: torch.Tensor, q: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """L2[0,1] inner product over the last ``dims`` axes (the first of them is time)."""
    n = p.shape[-dims]
    return torch.sum(p * q, dim=_axes(p, dims)) / n


def norm(v: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """L2[0,1] norm, with a finite gradient at 0."""
    return torch.sqrt(torch.clamp(inner(v, v, dims), min=0.0) + _EPS)


def _b(x: torch.Tensor, dims: int) -> torch.Tensor:
    return x.reshape(x.shape + (1,) * dims)


def sinc(t: torch.Tensor) -> torch.Tensor:
    """``sin(t)/t`` with the limit 1 at 0 (Taylor below 1e-4), exportable to ONNX."""
    safe = torch.where(t.abs() < _SMALL, torch.ones_like(t), t)
    return torch.where(t.abs() < _SMALL, 1.0 - t * t / 6.0, torch.sin(safe) / safe)


def normalise_point(q: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """Scale ``q`` onto the unit sphere."""
    return q / _b(norm(q, dims), dims)


def to_tangent(p: torch.Tensor, v: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """Project ``v`` onto the tangent space at unit ``p``: ``v - <p, v> p``."""
    return v - _b(inner(p, v, dims), dims) * p


def distance(p: torch.Tensor, q: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """Geodesic distance in ``[0, pi]``."""
    c = inner(p, q, dims)
    w = q - _b(c, dims) * p
    return torch.atan2(norm(w, dims), c)


def exp_map(p: torch.Tensor, v: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """``exp_p(v) = cos|v| p + sin|v| v/|v|`` (eq. 4), ``exp_p(0) = p``."""
    theta = norm(v, dims)
    return _b(torch.cos(theta), dims) * p + _b(sinc(theta), dims) * v


def _orthogonal_direction(p: torch.Tensor, dims: int) -> torch.Tensor:
    """The fixed unit tangent direction of the numpy version (antipodal ``log``)."""
    shape = p.shape[-dims:]
    size = int(torch.tensor(shape).prod())
    idx = torch.arange(size, dtype=p.dtype, device=p.device)
    e = torch.cos(idx).reshape(shape).expand_as(p)
    u = to_tangent(p, e, dims)
    e2 = torch.sin(idx + 0.5).reshape(shape).expand_as(p)
    u2 = to_tangent(p, e2, dims)
    u = torch.where(_b(norm(u, dims) < 1e-6, dims), u2, u)
    return u / _b(norm(u, dims), dims)


def log_map(p: torch.Tensor, q: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """``log_p(q) = theta/sin(theta) (q - cos(theta) p)`` (eq. 3); ``log_p(p) = 0``; antipodal: fixed pi."""
    p, q = torch.broadcast_tensors(p, q)
    c = inner(p, q, dims)
    w = q - _b(c, dims) * p
    s2 = torch.clamp(inner(w, w, dims), min=0.0)
    s = torch.sqrt(s2 + _EPS)
    theta = torch.atan2(s, c)
    positive = s2 > 0
    scale = torch.where(positive, theta / torch.where(positive, s, torch.ones_like(s)), torch.ones_like(s))
    v = _b(scale, dims) * w
    antipodal = (torch.sqrt(s2) <= 1e-15) & (theta > torch.pi / 2)
    if bool(antipodal.any()):
        v = torch.where(_b(antipodal, dims), torch.pi * _orthogonal_direction(p, dims), v)
    return v


def geodesic(p: torch.Tensor, q: torch.Tensor, tau: torch.Tensor, dims: int = 3) -> torch.Tensor:
    """Points ``exp_p(tau log_p(q))``; ``tau`` (m,) is prepended to the batch shape."""
    v = log_map(p, q, dims)
    tau = tau.to(v.dtype).reshape(tau.shape + (1,) * v.ndim)
    return exp_map(p, tau * v, dims)
