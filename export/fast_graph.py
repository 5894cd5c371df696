"""The graph of S2D-Dec shipped before the fused graph (:mod:`export.fused_graph`, what the export writes
now): the *same* function as :class:`training.s2d.decoder.S2DDecoder`, reordered for onnxruntime on a CPU.
Kept as the benchmarks' baseline (``python -m benchmarks.decoder_graphs``, docs/results/decoder_graphs.json) and
``python -m export.export_decoder --graph fast``.

:class:`FastS2D` wraps a trained ``S2DDecoder`` (sharing its weights, adding only index/weight buffers) and
computes its output up to float32 reassociation (<= 1e-4 mm against torch). The plain reference graph, used
for parity, is the ``S2DDecoder`` module itself exported as is (``export_decoder_checkpoint(..., fast=False)``).

* **vertex-major layout** ``(V, B, C)`` inside the graph: every Gather picks whole contiguous ``B*C`` rows on
  axis 0 and every MatMul runs on ``(V*B, C)``; one Transpose in after the first Linear and one out before
  the output (``(B, N, 3)`` as the contract says).
* **up-sampling** as three Gathers weighted and added, ``x[i0] w0 + x[i1] w1 + x[i2] w2``, instead of
  one Gather to ``(.., V, 3, C)`` + Mul + a ``ReduceSum`` over a middle axis (the slowest kernel before).
* **linear-first spiral convs** wherever ``C_out < C_in`` (``128->64, 64->32, 32->16, 16->3`` in the
  default): ``Y = x W_s`` for all ``S`` spiral positions at once (one broadcast MatMul), then the ``S``
  needed ``C_out``-blocks per vertex are gathered and added (``S`` Gathers + Adds of ``(V, B, C_out)``) --
  ``S*C_out`` instead of ``S*C_in`` floats gathered per vertex, the same multiply-adds. Other convs gather
  first (one Gather of the spiral, then the Linear).
* float32 everywhere, int64 indices, no scatter, no control flow, dynamic batch: a drop-in for
  :func:`export.export_decoder.export_decoder`.
"""

from __future__ import annotations

import torch
from torch import nn


def _add_all(xs: list[torch.Tensor]) -> torch.Tensor:
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


class FastS2D(nn.Module):
    """``S2DDecoder``'s function, ``(B, 68, 3)`` mm -> ``(B, N, 3)`` mm, as a faster graph.

    ``modes[k]`` says how conv ``k`` is computed: ``"gather-first"`` or ``"linear-first"``.
    """

    def __init__(self, s2d: nn.Module):
        super().__init__()
        self.s2d = s2d
        for k, up in enumerate(s2d.ups):
            idx, w = up.up_idx.reshape(up.num_vertices, 3), up.up_w.reshape(up.num_vertices, 3)
            for j in range(3):
                self.register_buffer(f"ui{k}_{j}", idx[:, j].contiguous())
                self.register_buffer(f"uw{k}_{j}", w[:, j].reshape(-1, 1, 1).contiguous())
        self.modes: list[str] = []
        for k, conv in enumerate(s2d.convs):
            v, s = conv.num_vertices, conv.length
            sp = conv.spiral_idx.reshape(v, s)
            if conv.out_channels < conv.in_channels:
                rows = torch.arange(s) * v + sp  # (V, S): row of Y for spiral position j
                for j in range(s):
                    self.register_buffer(f"si{k}_{j}", rows[:, j].contiguous())
                self.modes.append("linear-first")
            else:
                self.modes.append("gather-first")

    # -------------------------------------------------------------------------------------------- layers
    def _up(self, k: int, x: torch.Tensor) -> torch.Tensor:
        return _add_all([x.index_select(0, getattr(self, f"ui{k}_{j}")) * getattr(self, f"uw{k}_{j}")
                         for j in range(3)])

    def _conv(self, k: int, x: torch.Tensor) -> torch.Tensor:
        conv, mode = self.s2d.convs[k], self.modes[k]
        v, s, cin, cout = conv.num_vertices, conv.length, conv.in_channels, conv.out_channels
        lin = conv.linear
        if mode == "gather-first":
            g = x.index_select(0, conv.spiral_idx)
            g = g.reshape(v, s, -1, cin).transpose(1, 2).reshape(v, -1, s * cin)
            return torch.matmul(g, lin.weight.t()) + lin.bias
        w3 = lin.weight.reshape(cout, s, cin).permute(1, 2, 0)  # (S, cin, cout)
        # linear-first: Y_j = x W_j as one broadcast MatMul: (S, V*B, cout) -> rows (S*V, B, cout)
        y = torch.matmul(x.reshape(1, -1, cin), w3).reshape(s * v, -1, cout)
        return _add_all([y.index_select(0, getattr(self, f"si{k}_{j}")) for j in range(s)]) + lin.bias

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        m = self.s2d
        b = landmark_displacement.shape[0]
        x = m.fc(landmark_displacement.reshape(b, -1) / m.in_scale).reshape(b, m.sizes[-1], m.channels[0])
        x = x.transpose(0, 1)  # (V, B, C)
        for k in range(len(m.convs) - 1):
            x = self._up(k, m.act(self._conv(k, x)))
        x = self._conv(len(m.convs) - 1, x) * m.out_scale
        return x.transpose(0, 1)
