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


def generator_loss(critic: nn.Module, fake_v: torch.Tensor, fake_a: torch.Tensor, real_v: torch.Tensor,
                   real_a: torch.Tensor, start: torch.Tensor, end: torch.Tensor, alpha_adv: float = 1.0,
                   alpha_rec: float = 10.0) -> tuple[torch.Tensor, dict[str, float]]:
    """``alpha1 L_adv + alpha2 L_r`` with ``L_adv = -D(G(z, c))``."""
    adv = -critic(fake_v, fake_a, start, end).mean()
    rec = reconstruction_loss(fake_v, fake_a, real_v, real_a)
    return alpha_adv * adv + alpha_rec * rec, {"adv": float(adv.detach()), "rec": float(rec.detach())}
