"""Motion3DGAN networks (paper Sec. 3.1), sized for a CPU: a conditional generator and a critic.

Shapes: a motion's tangent vector at the reference point ``p`` is ``(B, 29, 204)`` (29 SRVF samples x
68 landmarks x 3, flattened per sample; the sphere maths use ``dims=2`` on it). Labels are int64
indices into the label set; the condition is the pair (start, end), one-hot each.

* :class:`Generator` ``(z (B, 128), start, end) -> (tangent (B, 29, 204), log_amplitude_std (B,))``:
  FC -> (C, 8) -> two linear up-samplings (x2) in time, each followed by a 1D convolution -> a per-sample
  linear decoder to the 204 coordinates, cropped to 29 samples, projected onto the tangent space at ``p``. The amplitude (curve
  length) head is an MLP on (z, labels) giving the *standardised* log-amplitude ``(log L - mu) / sigma``;
  with ``amp_from_motion`` it also sees the motion branch's features (time-averaged), so that the curve
  length agrees with the motion it scales (a transition's end is ``start + amplitude x`` the unit motion's
  integral: an amplitude drawn apart from the motion lands the end off the target apex, issue 14).
* :class:`Critic` ``(tangent (B, 29, 204), log_amplitude_std (B,), start, end) -> score (B,)``: the
  labels are added to a per-sample linear encoding of the coordinates, strided 1D convolutions -> FC with the labels and the
  amplitude -> one score. No normalisation layers (WGAN-GP penalises per-sample gradients). With
  ``critic_sees_end`` the FC also gets the motion's end move ``x_T - x_0`` (:func:`end_displacement`, the
  SRVF integrated with its amplitude), so a sample whose end misses its label's apex is easy to tell apart.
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
    amp_from_motion: bool = False  # the amplitude head also sees the motion features (False: the first models)
    critic_sees_end: bool = False  # the critic also sees the end move x_T - x_0 (False: the first models)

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
        amp_in = cfg.noise_dim + 2 * L + (c if cfg.amp_from_motion else 0)
        self.amp = nn.Sequential(nn.Linear(amp_in, cfg.amp_hidden), nn.LeakyReLU(0.2),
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
        if self.cfg.amp_from_motion:
            x = torch.cat([x, h.mean(dim=2)], dim=1)
        return v, self.amp(x)[:, 0]


def _pad_inputs(state: dict, own: dict, key: str) -> dict:
    """``state`` with the Linear weight ``key`` given zero columns for the inputs ``own`` has and it lacks."""
    have, want = state[key], own[key]
    if have.shape != want.shape and have.shape[0] == want.shape[0] and have.shape[1] < want.shape[1]:
        state[key] = torch.cat([have, have.new_zeros(want.shape[0], want.shape[1] - have.shape[1])], dim=1)
    return state


def adapt_generator_state(state: dict, generator: Generator) -> dict:
    """A generator state dict made loadable into ``generator``: an amplitude head trained without the motion
    features gets zero weights for them (the same function until training moves them)."""
    return _pad_inputs(dict(state), generator.state_dict(), "amp.0.weight")


def end_displacement(p: torch.Tensor, v: torch.Tensor, log_amp_std: torch.Tensor, log_mean: torch.Tensor,
                     log_std: torch.Tensor) -> torch.Tensor:
    """The move ``x_T - x_0`` ``(B, 204)`` (normalised units) of motions given as tangent vectors ``v`` (B, 29, 204)
    at ``p`` and standardised log-amplitudes: ``L * mean_i |u_i| u_i`` with ``u = exp_p(v)``, the rectangle rule
    of ``facemotion_runtime.srvf.curve_from_srvf``."""
    u = st.exp_map(p, v, dims=2)
    amp = torch.exp(log_amp_std * log_std + log_mean)
    speed = torch.sqrt((u * u).sum(-1, keepdim=True) + 1e-30)
    return amp[:, None] * (speed * u).mean(dim=1)


def adapt_critic_state(state: dict, critic: Critic) -> dict:
    """A critic state dict made loadable into ``critic``: parts it lacks (the end features of
    ``critic_sees_end``) keep ``critic``'s own values, and the FC's new inputs start with zero weights."""
    own = critic.state_dict()
    return _pad_inputs({k: state.get(k, v) for k, v in own.items()}, own, "fc.0.weight")


class Critic(nn.Module):
    """Tangent vector + standardised log-amplitude + label pair -> Wasserstein score."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        c, L = cfg.critic_channels, cfg.num_labels
        end = 0
        if cfg.critic_sees_end:  # the reference point and amplitude statistics: set_reference()
            end = cfg.critic_features
            self.register_buffer("p", torch.zeros(SAMPLES, DIM))
            self.register_buffer("end_stats", torch.tensor([0.0, 1.0, 1.0]))  # log mean, log std, move RMS
            self.end_features = nn.Linear(DIM, end)
        self.features = nn.Linear(DIM, cfg.critic_features)  # per-sample linear encoder
        self.label_features = nn.Linear(2 * L, cfg.critic_features, bias=False)
        self.conv1 = nn.Conv1d(cfg.critic_features, c, 4, stride=2, padding=1)  # 29 -> 14
        self.conv2 = nn.Conv1d(c, c, 4, stride=2, padding=1)  # 14 -> 7
        self.fc = nn.Sequential(nn.Linear(c * 7 + 2 * L + 1 + end, cfg.critic_hidden), nn.LeakyReLU(0.2),
                                nn.Linear(cfg.critic_hidden, 1))

    def set_reference(self, p: torch.Tensor, log_mean: float, log_std: float, move_rms: float) -> None:
        """What :func:`end_displacement` needs (``critic_sees_end``): ``p`` and the amplitude statistics."""
        self.p.copy_(p.reshape(SAMPLES, DIM))
        self.end_stats.copy_(torch.tensor([log_mean, log_std, max(move_rms, 1e-12)]))

    def forward(self, v: torch.Tensor, log_amp: torch.Tensor, start: torch.Tensor,
                end: torch.Tensor) -> torch.Tensor:
        c = one_hot_pair(start, end, self.cfg.num_labels)
        # tangent entries are ~1/sqrt(DIM); rescale so the first layer sees O(1) inputs
        x = self.features(v * (DIM**0.5)) + self.label_features(c)[:, None, :]  # (B, 29, F)
        h = F.leaky_relu(x, 0.2).transpose(1, 2)
        h = F.leaky_relu(self.conv1(h), 0.2)
        h = F.leaky_relu(self.conv2(h), 0.2)
        h = torch.cat([h.flatten(1), c, log_amp[:, None]], dim=1)
        if self.cfg.critic_sees_end:
            move = end_displacement(self.p, v, log_amp, self.end_stats[0], self.end_stats[1]) / self.end_stats[2]
            h = torch.cat([h, F.leaky_relu(self.end_features(move), 0.2)], dim=1)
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


class LabelClassifier(nn.Module):
    """Tangent vector + standardised log-amplitude -> logits ``(B, 2, L)`` of the start and the end label.

    The auxiliary classifier of an AC-GAN (Odena et al. 2017), kept apart from the critic so that the
    gradient penalty stays on the Wasserstein score alone: trained on the real training motions, then
    frozen; the generator is rewarded when its samples are recognised as their label pair
    (:func:`training.gan.aux_classifier.label_loss`). The body is the critic's, without the labels.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        c, L = cfg.critic_channels, cfg.num_labels
        self.features = nn.Linear(DIM, cfg.critic_features)
        self.conv1 = nn.Conv1d(cfg.critic_features, c, 4, stride=2, padding=1)  # 29 -> 14
        self.conv2 = nn.Conv1d(c, c, 4, stride=2, padding=1)  # 14 -> 7
        self.fc = nn.Sequential(nn.Linear(c * 7 + 1, cfg.critic_hidden), nn.LeakyReLU(0.2),
                                nn.Linear(cfg.critic_hidden, 2 * L))

    def forward(self, v: torch.Tensor, log_amp: torch.Tensor) -> torch.Tensor:
        h = F.leaky_relu(self.features(v * (DIM**0.5)), 0.2).transpose(1, 2)
        h = F.leaky_relu(self.conv1(h), 0.2)
        h = F.leaky_relu(self.conv2(h), 0.2)
        return self.fc(torch.cat([h.flatten(1), log_amp[:, None]], dim=1)).reshape(-1, 2, self.cfg.num_labels)
