"""Motion3DGAN networks (paper Sec. 3.1), sized for a CPU: a conditional generator and a critic.

Shapes: a motion's tangent vector at the reference point ``p`` is ``(B, 29, 204)`` (29 SRVF samples x
68 landmarks x 3, flattened per sample; the sphere maths use ``dims=2`` on it). Labels are int64
indices into the label set; the condition is the pair (start, end), one-hot each.

* :class:`Generator` ``(z (B, 128), start, end) -> (tangent (B, 29, 204), log_amplitude_std (B,))``:
  FC -> (C, 8) -> two linear up-samplings (x2) in time, each followed by a 1D convolution -> a per-sample
  linear decoder to the 204 coordinates, cropped to 29 samples, projected onto the tangent space at ``p``. The amplitude (curve
  length) head is an MLP on (z, labels) giving the *standardised* log-amplitude ``(log L - mu) / sigma``.
* :class:`Critic` ``(tangent (B, 29, 204), log_amplitude_std (B,), start, end) -> score (B,)``: the
  labels are added to a per-sample linear encoding of the coordinates, strided 1D convolutions -> FC with the labels and the
  amplitude -> one score. No normalisation layers (WGAN-GP penalises per-sample gradients).
* :class:`ExportGenerator` wraps a generator for ONNX: ``(z, start, end) -> (srvf (B, 29, 68, 3) unit,
  amplitude (B,))`` with ``exp_p`` and the amplitude statistics inside the graph (``p`` a buffer).
No data-dependent control flow anywhere, so everything traces to ONNX.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

from . import sphere_torch as st

SAMPLES = 29  # SRVF samples of a 30-frame transition
LANDMARKS = 68
DIM = LANDMARKS * 3


@dataclass
class ModelConfig:
    """Sizes of the networks (the defaults are the shipped model)."""

    num_labels: int = 13
    noise_dim: int = 128
    gen_channels: int = 64
    gen_hidden: int = 256
    critic_features: int = 48
    critic_channels: int = 64
    critic_hidden: int = 128
    amp_hidden: int = 64

    def to_dict(self) -> dict:
        return asdict(self)


def one_hot_pair(start: torch.Tensor, end: torch.Tensor, num_labels: int) -> torch.Tensor:
    """Condition vector ``(B, 2L)``: one-hot start then one-hot end."""
    return torch.cat([F.one_hot(start, num_labels), F.one_hot(end, num_labels)], dim=1).float()


class Generator(nn.Module):
    """Noise + label pair -> tangent vector at ``p`` and standardised log-amplitude."""

    def __init__(self, cfg: ModelConfig, p: torch.Tensor):
        super().__init__()
        self.cfg = cfg
        c, L = cfg.gen_channels, cfg.num_labels
        self.register_buffer("p", p.reshape(SAMPLES, DIM).float().clone())
        self.fc = nn.Sequential(nn.Linear(cfg.noise_dim + 2 * L, cfg.gen_hidden), nn.LeakyReLU(0.2),
                                nn.Linear(cfg.gen_hidden, c * 8), nn.LeakyReLU(0.2))
        self.conv1 = nn.Conv1d(c + 2 * L, c, 3, padding=1)
        self.conv2 = nn.Conv1d(c, c, 3, padding=1)
        self.out = nn.Linear(c, DIM)  # per-sample linear decoder to the 204 coordinates
        self.amp = nn.Sequential(nn.Linear(cfg.noise_dim + 2 * L, cfg.amp_hidden), nn.LeakyReLU(0.2),
                                 nn.Linear(cfg.amp_hidden, 1))
        nn.init.normal_(self.out.weight, std=0.01)
        nn.init.zeros_(self.out.bias)

    def forward(self, z: torch.Tensor, start: torch.Tensor, end: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        c = one_hot_pair(start, end, self.cfg.num_labels)
        x = torch.cat([z, c], dim=1)
        h = self.fc(x).reshape(-1, self.cfg.gen_channels, 8)
        h = F.interpolate(h, scale_factor=2.0, mode="linear", align_corners=False)  # 16
        h = torch.cat([h, c[:, :, None].expand(-1, -1, 16)], dim=1)
        h = F.leaky_relu(self.conv1(h), 0.2)
        h = F.interpolate(h, scale_factor=2.0, mode="linear", align_corners=False)  # 32
        h = F.leaky_relu(self.conv2(h), 0.2)
        v = self.out(h[:, :, :SAMPLES].transpose(1, 2))  # (B, 29, 204)
        v = st.to_tangent(self.p, v, dims=2)
        return v, self.amp(x)[:, 0]


class Critic(nn.Module):
    """Tangent vector + standardised log-amplitude + label pair -> Wasserstein score."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        c, L = cfg.critic_channels, cfg.num_labels
        self.features = nn.Linear(DIM, cfg.critic_features)  # per-sample linear encoder
        self.label_features = nn.Linear(2 * L, cfg.critic_features, bias=False)
        self.conv1 = nn.Conv1d(cfg.critic_features, c, 4, stride=2, padding=1)  # 29 -> 14
        self.conv2 = nn.Conv1d(c, c, 4, stride=2, padding=1)  # 14 -> 7
        self.fc = nn.Sequential(nn.Linear(c * 7 + 2 * L + 1, cfg.critic_hidden), nn.LeakyReLU(0.2),
                                nn.Linear(cfg.critic_hidden, 1))

    def forward(self, v: torch.Tensor, log_amp: torch.Tensor, start: torch.Tensor,
                end: torch.Tensor) -> torch.Tensor:
        c = one_hot_pair(start, end, self.cfg.num_labels)
        # tangent entries are ~1/sqrt(DIM); rescale so the first layer sees O(1) inputs
        x = self.features(v * (DIM**0.5)) + self.label_features(c)[:, None, :]  # (B, 29, F)
        h = F.leaky_relu(x, 0.2).transpose(1, 2)
        h = F.leaky_relu(self.conv1(h), 0.2)
        h = F.leaky_relu(self.conv2(h), 0.2)
        h = torch.cat([h.flatten(1), c, log_amp[:, None]], dim=1)
        return self.fc(h)[:, 0]


class ExportGenerator(nn.Module):
    """The ONNX contract: ``(z, start, end) -> (srvf (B, 29, 68, 3) unit, amplitude (B,))``."""

    def __init__(self, generator: Generator, log_amp_mean: float, log_amp_std: float):
        super().__init__()
        self.generator = generator
        self.register_buffer("log_amp_mean", torch.tensor(float(log_amp_mean)))
        self.register_buffer("log_amp_std", torch.tensor(float(log_amp_std)))

    def forward(self, z: torch.Tensor, start: torch.Tensor, end: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        v, a = self.generator(z, start, end)
        q = st.exp_map(self.generator.p, v, dims=2)
        q = st.normalise_point(q, dims=2)  # exactly unit in float32
        amplitude = torch.exp(a * self.log_amp_std + self.log_amp_mean)
        return q.reshape(-1, SAMPLES, LANDMARKS, 3), amplitude
