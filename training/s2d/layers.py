"""The two graph layers of S2D-Dec, as plain gathers (SpiralNet++ style); tensors are (B, V, C).

* :class:`SpiralConv`: gather each vertex's spiral ``x[:, spiral_idx]`` -> (B, V, L*C) -> ``nn.Linear``.
* :class:`Upsample`: each fine vertex is a fixed convex combination of <= 3 coarse vertices,
  ``(x[:, up_idx] * up_w[..., None]).sum(2)``.
Indices and weights are registered buffers, so the ONNX graph is Gather + MatMul + Mul + ReduceSum:
no sparse tensors, no scatter, no data-dependent control flow.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn


class SpiralConv(nn.Module):
    """Spiral convolution over fixed ``spiral_idx`` (V, L) int64: (B, V, C_in) -> (B, V, C_out)."""

    def __init__(self, in_channels: int, out_channels: int, spiral_idx: np.ndarray | torch.Tensor):
        super().__init__()
        idx = torch.as_tensor(np.asarray(spiral_idx), dtype=torch.int64)
        self.num_vertices, self.length = int(idx.shape[0]), int(idx.shape[1])
        self.in_channels, self.out_channels = in_channels, out_channels
        self.register_buffer("spiral_idx", idx.reshape(-1).contiguous())
        self.linear = nn.Linear(in_channels * self.length, out_channels)
        nn.init.xavier_uniform_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.index_select(1, self.spiral_idx).reshape(x.shape[0], self.num_vertices, -1)
        return self.linear(x)

    def flops(self) -> int:
        """Multiply-adds x 2 (plus bias) per frame."""
        return 2 * self.num_vertices * self.length * self.in_channels * self.out_channels \
            + self.num_vertices * self.out_channels


class Upsample(nn.Module):
    """Barycentric up-sampling by ``up_idx`` (V_fine, 3) int64 and ``up_w`` (V_fine, 3) float32."""

    def __init__(self, up_idx: np.ndarray | torch.Tensor, up_w: np.ndarray | torch.Tensor):
        super().__init__()
        idx = torch.as_tensor(np.asarray(up_idx), dtype=torch.int64)
        self.num_vertices = int(idx.shape[0])
        self.register_buffer("up_idx", idx.reshape(-1).contiguous())
        self.register_buffer("up_w", torch.as_tensor(np.asarray(up_w), dtype=torch.float32).reshape(1, -1, 3, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        g = x.index_select(1, self.up_idx).reshape(x.shape[0], self.num_vertices, 3, x.shape[2])
        return (g * self.up_w).sum(2)

    def flops(self, channels: int) -> int:
        """3 multiplies + 2 adds per fine vertex and channel."""
        return 5 * self.num_vertices * channels
