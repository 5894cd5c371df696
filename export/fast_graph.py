"""The export graph of S2D-Dec: the *same* function as :class:`training.s2d.decoder.S2DDecoder`, reordered
for onnxruntime on a CPU (found by profiling the plain export; measured side by side with it in
docs/performance.md, "Decoder throughput", and by ``python -m benchmarks.decoder_graphs``).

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
* ``fuse_up=True`` (off by default; the performance work builds on it) folds each up-sampling into the next
  linear-first conv: ``Z = x W`` on the *coarse* level (4x fewer multiply-adds), then ``3*S`` weighted rows
  per fine vertex (one Gather + a batched MatMul); its gathered tensor grows with the batch.
  ``fuse_up="last"`` folds only the last up-sampling (into the 16 -> 3 conv).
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

    ``modes[k]`` says how conv ``k`` is computed: ``"gather-first"``, ``"linear-first"`` or ``"fused"``
    (its up-sampling folded in, only with ``fuse_up``).
    """

    def __init__(self, s2d: nn.Module, *, fuse_up: bool | str = False):
        super().__init__()
        if fuse_up not in (False, True, "last"):
            raise ValueError(f"fuse_up must be False, True or 'last', got {fuse_up!r}")
        self.s2d = s2d
        fuse_at = {False: (), True: range(1, len(s2d.convs)), "last": (len(s2d.convs) - 1,)}[fuse_up]
        self.fused = [k in fuse_at and c.out_channels < c.in_channels for k, c in enumerate(s2d.convs)]
        for k, up in enumerate(s2d.ups):
            idx, w = up.up_idx.reshape(up.num_vertices, 3), up.up_w.reshape(up.num_vertices, 3)
            for j in range(3):
                self.register_buffer(f"ui{k}_{j}", idx[:, j].contiguous())
                self.register_buffer(f"uw{k}_{j}", w[:, j].reshape(-1, 1, 1).contiguous())
        self.modes: list[str] = []
        for k, conv in enumerate(s2d.convs):
            v, s = conv.num_vertices, conv.length
            sp = conv.spiral_idx.reshape(v, s)
            if self.fused[k]:  # term (s, j): coarse row s*Vc + up_idx_j(sp[v, s]), weight up_w_j(sp[v, s])
                up = s2d.ups[k - 1]
                vc = s2d.convs[k - 1].num_vertices
                ui, uw = up.up_idx.reshape(-1, 3)[sp], up.up_w.reshape(-1, 3)[sp]  # (V, S, 3)
                self.register_buffer(f"fi{k}", (torch.arange(s).reshape(1, s, 1) * vc + ui).reshape(-1))
                self.register_buffer(f"fw{k}", uw.reshape(v, 1, s * 3).contiguous())
                self.modes.append("fused")
            elif conv.out_channels < conv.in_channels:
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
        if mode == "fused":  # x is the coarse level; Z_j = x W_j, then 3*S weighted rows per fine vertex
            z = torch.matmul(x.reshape(1, -1, cin), w3).reshape(-1, x.shape[1] * cout)  # (S*Vc, B*cout)
            g = z.index_select(0, getattr(self, f"fi{k}")).reshape(v, 3 * s, -1)
            return torch.matmul(getattr(self, f"fw{k}"), g).reshape(v, x.shape[1], cout) + lin.bias
        # linear-first: Y_j = x W_j as one broadcast MatMul: (S, V*B, cout) -> rows (S*V, B, cout)
        y = torch.matmul(x.reshape(1, -1, cin), w3).reshape(s * v, -1, cout)
        return _add_all([y.index_select(0, getattr(self, f"si{k}_{j}")) for j in range(s)]) + lin.bias

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        m = self.s2d
        b = landmark_displacement.shape[0]
        x = m.fc(landmark_displacement.reshape(b, -1) / m.in_scale).reshape(b, m.sizes[-1], m.channels[0])
        x = x.transpose(0, 1)  # (V, B, C)
        for k in range(len(m.convs) - 1):
            x = m.act(self._conv(k, x))
            if not self.fused[k + 1]:
                x = self._up(k, x)
        x = self._conv(len(m.convs) - 1, x) * m.out_scale
        return x.transpose(0, 1)
