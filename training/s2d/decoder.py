"""S2D-Dec: 68 landmark displacements (B, 68, 3) mm -> dense displacements (B, N, 3) mm.

Architecture (the Neural3DMM / official S2D decoder, 128 -> 64 -> 32 -> 32 -> 16 -> 3), on a
:class:`~training.s2d.hierarchy.Hierarchy` with ``levels`` = 4 down-samplings (meshes 0..4, 0 = full):

==========  =============================================  =====================
step        operation                                      mesh level, channels
==========  =============================================  =====================
input       x / in_scale, flatten 68*3 = 204               --
fc          Linear(204, N_4 * 128)                         level 4 (coarsest), 128
conv 1      SpiralConv 128 -> 64, ELU, Upsample            level 4 -> 3
conv 2      SpiralConv 64 -> 32, ELU, Upsample             level 3 -> 2
conv 3      SpiralConv 32 -> 32, ELU, Upsample             level 2 -> 1
conv 4      SpiralConv 32 -> 16, ELU, Upsample             level 1 -> 0
conv 5      SpiralConv 16 -> 3 (no activation)             level 0 (full), 3
output      * out_scale                                    (B, N, 3) mm
==========  =============================================  =====================

The paper's "five spiral convolution layers each followed by an up-sampling layer" has one more
up-sampling than a 4-level hierarchy has; as in Neural3DMM the last convolution runs at full
resolution without activation or up-sampling. ``channels`` has ``levels + 1`` entries. ``in_scale`` and
``out_scale`` are fixed scalar buffers (training-set standard deviations), so the exported graph needs
no external normalisation.
"""

from __future__ import annotations

import torch
from torch import nn

from .hierarchy import Hierarchy
from .layers import SpiralConv, Upsample


class S2DDecoder(nn.Module):
    """Spiral-convolution decoder from landmark displacements to dense displacements (mm)."""

    def __init__(self, hierarchy: Hierarchy, landmarks: int = 68,
                 channels: tuple[int, ...] = (128, 64, 32, 32, 16), out: int = 3,
                 activation: type[nn.Module] = nn.ELU, in_scale: float = 1.0, out_scale: float = 1.0):
        super().__init__()
        levels = hierarchy.levels
        if len(channels) != levels + 1:
            raise ValueError(f"channels needs {levels + 1} entries for a {levels}-level hierarchy, "
                             f"got {len(channels)}")
        self.landmarks, self.channels, self.out = landmarks, tuple(int(c) for c in channels), out
        self.sizes = list(hierarchy.sizes)
        self.register_buffer("in_scale", torch.tensor(float(in_scale)))
        self.register_buffer("out_scale", torch.tensor(float(out_scale)))
        self.fc = nn.Linear(landmarks * 3, self.sizes[levels] * channels[0])
        widths = [*self.channels, out]
        self.convs = nn.ModuleList(
            SpiralConv(widths[k], widths[k + 1], hierarchy.spirals[levels - k]) for k in range(levels + 1))
        self.ups = nn.ModuleList(
            Upsample(hierarchy.up_idx[levels - 1 - k], hierarchy.up_w[levels - 1 - k]) for k in range(levels))
        self.act = activation()

    @property
    def num_vertices(self) -> int:
        return self.sizes[0]

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        """(B, landmarks, 3) mm -> (B, N, 3) mm."""
        b = landmark_displacement.shape[0]
        x = self.fc(landmark_displacement.reshape(b, -1) / self.in_scale)
        x = x.reshape(b, self.sizes[-1], self.channels[0])
        for conv, up in zip(self.convs[:-1], self.ups):
            x = up(self.act(conv(x)))
        return self.convs[-1](x) * self.out_scale

    def flops_per_frame(self) -> int:
        """Floating-point operations of one frame: Linear + spiral convs + up-sampling (+ scaling, ELU)."""
        fc = 2 * self.fc.in_features * self.fc.out_features + self.fc.out_features
        convs = sum(c.flops() for c in self.convs)
        ups = sum(u.flops(c.out_channels) for u, c in zip(self.ups, self.convs))
        act = sum(c.num_vertices * c.out_channels for c in self.convs[:-1])
        scale = self.fc.in_features + self.num_vertices * self.out
        return int(fc + convs + ups + act + scale)

    def config(self) -> dict:
        """Constructor settings (plain types) for checkpoints."""
        return {"landmarks": self.landmarks, "channels": list(self.channels), "out": self.out,
                "in_scale": float(self.in_scale), "out_scale": float(self.out_scale), "sizes": self.sizes}
