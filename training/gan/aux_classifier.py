"""The auxiliary label classifier of Motion3DGAN's ``alpha_cls`` term (AC-GAN style, issue 14).

Diverse samples of a pair drift towards neighbouring end expressions (``mouth_middle`` read as
``mouth_side``): the adversarial and L1 terms do not say which label a sample must still look like.
:func:`fit_label_classifier` trains a :class:`~training.gan.models.LabelClassifier` on the real training
motions (tangent vectors at ``p`` and standardised log-amplitudes), deterministic from the seed;
:func:`label_loss` is the cross-entropy of a batch against its (start, end) labels, the term the
generator minimises with weight ``alpha_cls``. The classifier is frozen while the GAN trains and saved
in the checkpoint. It never sees held-out subjects; the evaluation's random forest is a different model.
"""

from __future__ import annotations

import torch
from torch.nn import functional as F

from .models import LabelClassifier, ModelConfig


def label_loss(clf: LabelClassifier, v: torch.Tensor, log_amp: torch.Tensor, start: torch.Tensor,
               end: torch.Tensor) -> torch.Tensor:
    """Mean cross-entropy of the start and the end label of ``v`` (B, 29, 204) / ``log_amp`` (B,)."""
    logits = clf(v, log_amp)
    return F.cross_entropy(logits[:, 0], start) + F.cross_entropy(logits[:, 1], end)


def accuracy(clf: LabelClassifier, v: torch.Tensor, log_amp: torch.Tensor, start: torch.Tensor,
             end: torch.Tensor) -> float:
    """Fraction of samples whose start *and* end label are both recognised."""
    with torch.no_grad():
        pred = clf(v, log_amp).argmax(-1)
    return float(((pred[:, 0] == start) & (pred[:, 1] == end)).float().mean())


def fit_label_classifier(v: torch.Tensor, log_amp: torch.Tensor, start: torch.Tensor, end: torch.Tensor,
                         cfg: ModelConfig, seed: int = 0, steps: int = 600, batch: int = 128,
                         noise: float = 0.05) -> tuple[LabelClassifier, float]:
    """Train the classifier on real motions; returns it (frozen, eval mode) and its training accuracy.

    ``noise``: Gaussian noise added to the tangent inputs, as a fraction of their RMS entry, so that the
    classifier's decision does not hinge on details a generator could exploit.
    """
    gen = torch.Generator().manual_seed(seed * 7919 + 17)
    with torch.random.fork_rng():
        torch.manual_seed(seed * 7919 + 17)
        clf = LabelClassifier(cfg)
    opt = torch.optim.Adam(clf.parameters(), lr=1e-3, weight_decay=1e-4)
    rms = float(v.pow(2).mean().sqrt())
    for _ in range(steps):
        idx = torch.randint(0, len(v), (min(batch, len(v)),), generator=gen)
        x = v[idx] + noise * rms * torch.randn(v[idx].shape, generator=gen)
        loss = label_loss(clf, x, log_amp[idx], start[idx], end[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    clf.eval().requires_grad_(False)
    return clf, accuracy(clf, v, log_amp, start, end)
