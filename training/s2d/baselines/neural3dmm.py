"""Neural3DMM-modified baseline: a spiral auto-encoder of the neutral conditions a spiral decoder.

As in the S2D-Dec paper's comparison, a spiral mesh encoder (Neural3DMM) maps the subject's neutral
(N, 3) mm to a 16-d identity latent; the latent is concatenated with the 204-d landmark displacement
and a spiral decoder (the :mod:`training.s2d.layers` SpiralConv / Upsample on the same
:class:`~training.s2d.hierarchy.Hierarchy` as S2D-Dec) outputs the dense displacement (N, 3) mm. It is
trained with the same loss as S2D-Dec (:class:`~training.s2d.losses.S2DLoss`, weighted L_pr) plus the
auto-encoder's neutral reconstruction term, so the latent encodes the face. Sizes are small (channels
``enc`` / ``dec``) to train in minutes on a CPU. Inputs are scaled by fixed training statistics.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from training.data.dataset import FaceData

from ..frames import frame_set
from ..hierarchy import Hierarchy, build_hierarchy
from ..layers import SpiralConv, Upsample
from ..losses import S2DLoss, landmark_weights


class Neural3DMMNet(nn.Module):
    """Encoder: neutral -> latent (``latent``); decoder: [latent, landmarks] -> displacement, plus neutral."""

    def __init__(self, h: Hierarchy, latent: int = 16, enc: tuple[int, ...] = (8, 16, 16, 32),
                 dec: tuple[int, ...] = (32, 32, 16, 16, 8), landmarks: int = 68):
        super().__init__()
        lv = h.levels
        self.sizes = list(h.sizes)
        self.dec_channels = dec
        widths = [3, *enc]
        self.enc_convs = nn.ModuleList(SpiralConv(widths[k], widths[k + 1], h.spirals[k]) for k in range(lv))
        for k in range(lv):
            self.register_buffer(f"down{k}", torch.as_tensor(h.down_idx[k], dtype=torch.int64))
        self.enc_fc = nn.Linear(self.sizes[lv] * enc[-1], latent)
        self.fc = nn.Linear(latent + landmarks * 3, self.sizes[lv] * dec[0])
        dw = [*dec, 3]
        self.dec_convs = nn.ModuleList(SpiralConv(dw[k], dw[k + 1], h.spirals[lv - k]) for k in range(lv + 1))
        self.ups = nn.ModuleList(Upsample(h.up_idx[lv - 1 - k], h.up_w[lv - 1 - k]) for k in range(lv))
        # the auto-encoder's own decoder of the neutral: latent -> coarse -> full
        self.ae_fc = nn.Linear(latent, self.sizes[lv] * dec[0])
        self.ae_convs = nn.ModuleList(SpiralConv(dw[k], dw[k + 1], h.spirals[lv - k]) for k in range(lv + 1))
        self.act = nn.ELU()

    def encode(self, neutral: torch.Tensor) -> torch.Tensor:
        x = neutral
        for k, conv in enumerate(self.enc_convs):
            x = self.act(conv(x)).index_select(1, getattr(self, f"down{k}"))
        return self.enc_fc(x.reshape(len(x), -1))

    def _decode(self, fc: nn.Linear, convs: nn.ModuleList, z: torch.Tensor) -> torch.Tensor:
        x = fc(z).reshape(len(z), self.sizes[-1], self.dec_channels[0])
        for conv, up in zip(convs[:-1], self.ups):
            x = up(self.act(conv(x)))
        return convs[-1](x)

    def forward(self, lm: torch.Tensor, latent: torch.Tensor) -> torch.Tensor:
        return self._decode(self.fc, self.dec_convs, torch.cat([latent, lm.reshape(len(lm), -1)], 1))

    def reconstruct(self, latent: torch.Tensor) -> torch.Tensor:
        return self._decode(self.ae_fc, self.ae_convs, latent)


class Neural3DMM:
    """``fit(FaceData)``; ``predict(lm_disp (B, 68, 3), neutrals (B, N, 3)) -> (B, N, 3)`` mm."""

    def __init__(self, hierarchy: Hierarchy | None = None, epochs: int = 20, batch: int = 16, lr: float = 1e-3,
                 latent: int = 16, ae_weight: float = 0.1, max_steps: int | None = None,
                 max_minutes: float | None = None, seed: int = 0, progress: bool = True, **net_kwargs):
        self.hierarchy, self.epochs, self.batch, self.lr = hierarchy, epochs, batch, lr
        self.latent, self.ae_weight, self.max_steps, self.seed = latent, ae_weight, max_steps, seed
        self.progress, self.net_kwargs, self.max_minutes = progress, net_kwargs, max_minutes
        self.name = "Neural3DMM"
        self.net: Neural3DMMNet | None = None

    def _neutral_in(self, neutrals: np.ndarray) -> torch.Tensor:
        return torch.as_tensor((np.asarray(neutrals, np.float32) - self.template) / self.n_scale)

    def fit(self, data: FaceData) -> Neural3DMM:
        torch.manual_seed(self.seed)
        fs = frame_set(data)
        self.template = fs.neutrals.mean(0).astype(np.float32)
        if self.hierarchy is None:
            self.hierarchy = build_hierarchy(self.template, data.faces)
        self.n_scale = float(np.std(fs.neutrals - self.template) or 1.0)
        self.in_scale = float(fs.landmark.std() or 1.0)
        self.out_scale = float(fs.dense.std() or 1.0)
        self.net = Neural3DMMNet(self.hierarchy, self.latent, landmarks=fs.landmark.shape[1], **self.net_kwargs)
        loss_fn = S2DLoss(landmark_weights(self.template, data.landmarks, data.faces), "dr+wpr")
        opt = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        neutral_in = self._neutral_in(fs.neutrals)  # (S, N, 3)
        rng = np.random.default_rng(self.seed)
        steps_per_epoch = max(1, len(fs) // self.batch)
        total = self.epochs * steps_per_epoch if self.max_steps is None else min(self.max_steps,
                                                                                 self.epochs * steps_per_epoch)
        budget = None if self.max_minutes is None else 60.0 * self.max_minutes
        t0 = time.time()
        self.net.train()
        step = 0
        with tqdm(total=total, desc="Neural3DMM", disable=not self.progress, mininterval=5) as bar:
            while step < total:
                for idx in np.array_split(rng.permutation(len(fs)), steps_per_epoch):
                    # cosine learning-rate decay over the steps or the time budget, whichever ends first
                    frac = step / max(total, 1)
                    if budget is not None:
                        frac = max(frac, (time.time() - t0) / budget)
                    if frac >= 1.0:
                        total = step
                    if step >= total:
                        break
                    for g in opt.param_groups:
                        g["lr"] = self.lr * 0.5 * (1.0 + np.cos(np.pi * min(frac, 1.0)))
                    subj, inv = np.unique(fs.subject[idx], return_inverse=True)
                    z = self.net.encode(neutral_in[subj])
                    lm = torch.as_tensor(fs.landmark[idx] / self.in_scale)
                    pred = self.net(lm, z[torch.as_tensor(inv.reshape(-1))]) * self.out_scale
                    loss, _ = loss_fn(pred, torch.as_tensor(fs.dense[idx]))
                    rec = (self.net.reconstruct(z) - neutral_in[subj]).abs().mean()
                    opt.zero_grad()
                    (loss + self.ae_weight * rec).backward()
                    opt.step()
                    step += 1
                    bar.update()
                    bar.set_postfix(loss=f"{float(loss.detach()):.3f}", refresh=False)
        self.net.eval()
        self.steps_ = step
        return self

    @torch.no_grad()
    def predict(self, lm_disp: np.ndarray, neutrals: np.ndarray) -> np.ndarray:
        if self.net is None:
            raise RuntimeError("Neural3DMM.predict called before fit")
        neutrals = np.asarray(neutrals, np.float32)
        flat = neutrals.reshape(len(neutrals), -1)
        uniq, inv = np.unique(flat, axis=0, return_inverse=True)
        z = self.net.encode(self._neutral_in(uniq.reshape(-1, *neutrals.shape[1:])))
        lm = torch.as_tensor(np.asarray(lm_disp, np.float32) / self.in_scale)
        return (self.net(lm, z[torch.as_tensor(inv.reshape(-1))]) * self.out_scale).numpy()
