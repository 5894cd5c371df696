"""A faster ONNX graph for the *same* S2D-Dec function, found by profiling the exported decoder.

:class:`FastS2D` wraps a :class:`training.s2d.decoder.S2DDecoder` (sharing its weights) and computes the
same output (to float rounding) with a different operation order where the profile was worst:

* **up-sampling** as three Gathers of ``(B, V_fine, C)`` weighted and added (``x[:, i0] w0 + x[:, i1] w1
  + x[:, i2] w2``) instead of one Gather to ``(B, V, 3, C)`` + Mul + ``ReduceSum`` over the middle axis
  (onnxruntime's ReduceSum on a middle axis was the single slowest kernel);
* the **last spiral conv** (16 -> 3 channels, no activation) *linear first*: ``Y = x W_s`` for all spiral
  positions at once (``(B, V, S*3)``, a MatMul), then one Gather of the ``S`` needed 3-vectors per vertex
  and a sum (a small MatMul with stacked identities) -- it gathers ``S*3`` floats per vertex instead of
  ``S*16``.
Same FLOPs up to the reassociation, no scatter, no control flow, dynamic batch -- a drop-in for export.
"""

from __future__ import annotations

import torch
from torch import nn


class FastS2D(nn.Module):
    """``S2DDecoder``'s function: ``(B, 68, 3)`` mm -> ``(B, N, 3)`` mm."""

    def __init__(self, s2d: nn.Module):
        super().__init__()
        self.s2d = s2d
        for k, up in enumerate(s2d.ups):
            idx = up.up_idx.reshape(up.num_vertices, 3)
            w = up.up_w.reshape(up.num_vertices, 3)
            for j in range(3):
                self.register_buffer(f"ui{k}_{j}", idx[:, j].contiguous())
                self.register_buffer(f"uw{k}_{j}", w[:, j].reshape(1, -1, 1).contiguous())
        last = s2d.convs[-1]
        v, s, cin, cout = last.num_vertices, last.length, last.in_channels, last.out_channels
        sp = last.spiral_idx.reshape(v, s)
        self.register_buffer("last_idx", (sp * s + torch.arange(s)).reshape(-1))  # row of Y.reshape(V*S, cout)
        self.register_buffer("summer", torch.eye(cout).repeat(s, 1))  # (S*cout, cout): sums the S blocks
        self.last_shape = (v, s, cin, cout)

    def _up(self, k: int, x: torch.Tensor) -> torch.Tensor:
        return sum(x.index_select(1, getattr(self, f"ui{k}_{j}")) * getattr(self, f"uw{k}_{j}") for j in range(3))

    def _last(self, x: torch.Tensor) -> torch.Tensor:
        v, s, cin, cout = self.last_shape
        lin = self.s2d.convs[-1].linear
        w = lin.weight.reshape(cout, s, cin).permute(2, 1, 0).reshape(cin, s * cout)  # Y[..., s*cout + o]
        y = torch.matmul(x, w).reshape(x.shape[0], v * s, cout)
        g = y.index_select(1, self.last_idx).reshape(x.shape[0], v, s * cout)
        return torch.matmul(g, self.summer) + lin.bias

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        m = self.s2d
        b = landmark_displacement.shape[0]
        x = m.fc(landmark_displacement.reshape(b, -1) / m.in_scale).reshape(b, m.sizes[-1], m.channels[0])
        for k, conv in enumerate(m.convs[:-1]):
            x = self._up(k, m.act(conv(x)))
        return self._last(x) * m.out_scale
