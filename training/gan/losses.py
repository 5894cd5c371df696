"""Motion3DGAN losses (paper eqs. 2, 5, 6): WGAN-GP critic loss and the generator's adversarial + L1 terms.

All inputs live in the tangent space at ``p``: tangent vectors ``(B, 29, 204)`` and standardised
log-amplitudes ``(B,)``. The critic sees the pair (tangent, log-amplitude); the gradient penalty is taken
on random interpolates of both (eq. 5). The L1 reconstruction (eq. 6) compares a generated sample with a
real sample of the same label pair, element-wise mean absolute difference of the tangent vector plus the
same for the standardised log-amplitude.
"""

from __future__ import annotations

import torch
from torch import nn


def gradient_penalty(critic: nn.Module, real_v: torch.Tensor, real_a: torch.Tensor, fake_v: torch.Tensor,
                     fake_a: torch.Tensor, start: torch.Tensor, end: torch.Tensor,
                     generator: torch.Generator | None = None) -> torch.Tensor:
    """``E[(||grad D(x_hat)||_2 - 1)^2]`` on ``x_hat = eps x_real + (1 - eps) x_fake`` (eq. 5)."""
    eps = torch.rand(len(real_v), generator=generator, dtype=real_v.dtype)
    v = (eps[:, None, None] * real_v + (1 - eps[:, None, None]) * fake_v).requires_grad_(True)
    a = (eps * real_a + (1 - eps) * fake_a).requires_grad_(True)
    score = critic(v, a, start, end)
    gv, ga = torch.autograd.grad(score.sum(), (v, a), create_graph=True)
    g2 = gv.pow(2).flatten(1).sum(1) + ga.pow(2)
    return ((torch.sqrt(g2 + 1e-12) - 1.0) ** 2).mean()


def critic_loss(critic: nn.Module, real_v: torch.Tensor, real_a: torch.Tensor, fake_v: torch.Tensor,
                fake_a: torch.Tensor, start: torch.Tensor, end: torch.Tensor, gp_weight: float = 10.0,
                generator: torch.Generator | None = None) -> tuple[torch.Tensor, dict[str, float]]:
    """WGAN-GP critic loss ``D(fake) - D(real) + lambda GP``; returns (loss, logs)."""
    d_real = critic(real_v, real_a, start, end).mean()
    d_fake = critic(fake_v, fake_a, start, end).mean()
    gp = gradient_penalty(critic, real_v, real_a, fake_v, fake_a, start, end, generator)
    loss = d_fake - d_real + gp_weight * gp
    return loss, {"wdist": float((d_real - d_fake).detach()), "gp": float(gp.detach())}


def reconstruction_loss(fake_v: torch.Tensor, fake_a: torch.Tensor, real_v: torch.Tensor,
                        real_a: torch.Tensor) -> torch.Tensor:
    """L1 between generated and real samples of the same label pair (eq. 6), tangent + log-amplitude.

    The tangent term is the mean absolute entry scaled by ``sqrt(204)`` so that both terms are O(1).
    """
    dim = fake_v.shape[-1]
    return (fake_v - real_v).abs().mean() * dim**0.5 + (fake_a - real_a).abs().mean()


def nearest_reconstruction_loss(fake_v: torch.Tensor, fake_a: torch.Tensor, real_v: torch.Tensor,
                                real_a: torch.Tensor) -> torch.Tensor:
    """Each real sample against the *nearest* of ``m`` generated samples of its label pair (IMLE-style).

    ``fake_v`` (m, B, 29, 204), ``fake_a`` (m, B); per-sample L1 as :func:`reconstruction_loss`, the minimum
    over the ``m`` samples, averaged over the batch. Unlike the plain L1 (whose optimum is the pair's
    median, every noise mapped to it), its optimum spreads the samples over the real ones: for every real
    motion some noise lands near it.
    """
    dim = fake_v.shape[-1]
    per = (fake_v - real_v[None]).abs().mean(dim=(-2, -1)) * dim**0.5 + (fake_a - real_a[None]).abs()
    return per.min(dim=0).values.mean()


def mode_seeking_ratio(v1: torch.Tensor, a1: torch.Tensor, v2: torch.Tensor, a2: torch.Tensor, z1: torch.Tensor,
                       z2: torch.Tensor) -> torch.Tensor:
    """How far two samples of the same label pairs lie apart per unit of noise distance (Mao et al. 2019).

    ``mean |G(z1,c) - G(z2,c)| / mean |z1 - z2|`` with the same scaling as :func:`reconstruction_loss`:
    near 0 when the generator ignores its noise.
    """
    dim = v1.shape[-1]
    out = (v1 - v2).abs().mean() * dim**0.5 + (a1 - a2).abs().mean()
    return out / (z1 - z2).abs().mean()


def generator_loss(critic: nn.Module, fake_v: torch.Tensor, fake_a: torch.Tensor, real_v: torch.Tensor,
                   real_a: torch.Tensor, start: torch.Tensor, end: torch.Tensor, alpha_adv: float = 1.0,
                   alpha_rec: float = 10.0, alpha_div: float = 0.0,
                   second: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None
                   ) -> tuple[torch.Tensor, dict[str, float]]:
    """``alpha1 L_adv + alpha2 L_r (+ alpha_div / (ratio + 1e-5))`` with ``L_adv = -D(G(z, c))``.

    ``fake_v`` (m, B, 29, 204) / ``fake_a`` (m, B): ``m`` samples per real one; ``L_r`` is then
    :func:`nearest_reconstruction_loss` and ``L_adv`` averages over all of them. ``second`` = (fake_v2, fake_a2, z1, z2): a second sample of the same label pairs and both noises, for the
    mode-seeking term (MSGAN's ``1 / ratio``, :func:`mode_seeking_ratio`); only used when ``alpha_div > 0``.
    """
    if fake_v.dim() == 4:
        m = len(fake_v)
        adv = -critic(fake_v.flatten(0, 1), fake_a.flatten(0, 1), start.repeat(m), end.repeat(m)).mean()
        rec = nearest_reconstruction_loss(fake_v, fake_a, real_v, real_a)
        fake_v, fake_a = fake_v[0], fake_a[0]
    else:
        adv = -critic(fake_v, fake_a, start, end).mean()
        rec = reconstruction_loss(fake_v, fake_a, real_v, real_a)
    loss = alpha_adv * adv + alpha_rec * rec
    logs = {"adv": float(adv.detach()), "rec": float(rec.detach())}
    if second is not None:
        ratio = mode_seeking_ratio(fake_v, fake_a, *second)
        logs["ms_ratio"] = float(ratio.detach())
        if alpha_div > 0:
            loss = loss + alpha_div / (ratio + 1e-5)
    return loss, logs
