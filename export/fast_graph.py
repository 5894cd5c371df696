"""The export graph of S2D-Dec: the *same* function as :class:`training.s2d.decoder.S2DDecoder`, reordered
for onnxruntime on a CPU (found by profiling the plain export, see docs/performance.md).

:class:`FastS2D` wraps a trained ``S2DDecoder`` (sharing its weights, adding only index/weight buffers) and
computes its output up to float32 reassociation (<= 1e-4 mm against torch):

* **vertex-major layout** ``(V, B, C)`` inside the graph (``vertex_major=True``): every Gather picks whole
  contiguous ``B*C`` rows on axis 0 and every MatMul runs on ``(V*B, C)``; one Transpose in after the
  first Linear and one out before the output (``(B, N, 3)`` as the contract says).
* **up-sampling** as three Gathers weighted and added, ``x[i0] w0 + x[i1] w1 + x[i2] w2``, instead of
  one Gather to ``(.., V, 3, C)`` + Mul + a ``ReduceSum`` over a middle axis (the slowest kernel before).
* **linear-first spiral convs** wherever ``C_out < C_in`` (``128->64, 64->32, 32->16, 16->3`` in the
  default): ``Y = x W_s`` for all ``S`` spiral positions at once (one MatMul to ``(.., S*C_out)``), then
  the ``S`` needed ``C_out``-blocks per vertex are gathered and summed -- ``S*C_out`` instead of
  ``S*C_in`` floats gathered per vertex, the same multiply-adds. The sum is ``S`` Gathers + Adds of
  ``(V, B, C_out)`` (``sum_mode="gathers"``, the default) or one Gather + a MatMul with stacked
  identities (``"matmul"``; ``"auto"`` = matmul for ``C_out <= 4``).
* ``fuse_up=True`` (off by default) folds each up-sampling into the next linear-first conv: ``Z = x W`` on
  the *coarse* level (4x fewer multiply-adds), then ``3*S`` weighted rows per fine vertex (one Gather + a
  batched MatMul). Fastest at 30 frames per run, slowest at 1, and its gathered tensor grows with the batch.
  ``fuse_up="last"`` folds only the last up-sampling (into the 16 -> 3 conv): 36.8 vs 37.8 CPU ms at 4 frames
  per run, 36.4 vs 42.7 at 8 (lightly loaded rerun) -- within the noise at 4, so not the default yet.

Measured (bundled 5,094-vertex decoder, onnxruntime 1 thread, CPU ms per 30 frames, medians of 11 on a
loaded 2-core machine; /tmp bench in the commit message): plain graph 80.2 (4 frames per run: 86.7),
this default 49.5 at 4 frames per run (51.7 at 2, 52.4 at 8, 68.7 at 30); ``fuse_up`` 51.5 at 4, 53.5 at 30.
Rerun (``python -m export.fast_graph_bench CKPT --repeats 9``, lighter load): plain 76.7, default 42.4 at 4
frames per run (1.8x); batch-major 47.8; ``one_matmul`` 56.5; ``fuse_up`` 45.0 (51.7 at 30, default 62.3).
* ``one_matmul=True`` (off by default) computes a linear-first conv's ``Y`` as one ``(V*B, C_in) x (C_in,
  S*C_out)`` MatMul + a Transpose instead of ``S`` broadcast MatMuls: measured slower (56.5 vs 42.4 CPU ms
  at 4 frames per run).
* ``sum_op=True`` (off by default) exports each chain of Adds as one variadic ONNX ``Sum``: no gain
  measured (43.8 vs 43.5 CPU ms at 2 frames per run).
* float32 everywhere, int64 indices, no scatter, no control flow, dynamic batch: a drop-in for
  :func:`export.export_decoder.export_decoder`.
"""

from __future__ import annotations

import torch
from torch import nn


class _Sum(torch.autograd.Function):
    """Element-wise sum of same-shape tensors, exported as one ONNX ``Sum`` (one kernel, one output)."""

    @staticmethod
    def forward(ctx, *xs: torch.Tensor) -> torch.Tensor:  # noqa: ARG004 -- autograd signature
        out = xs[0]
        for x in xs[1:]:
            out = out + x
        return out

    @staticmethod
    def symbolic(g, *xs):
        return g.op("Sum", *xs)


def _sum(xs: list[torch.Tensor], fused: bool) -> torch.Tensor:
    if fused:
        return _Sum.apply(*xs)
    out = xs[0]
    for x in xs[1:]:
        out = out + x
    return out


class FastS2D(nn.Module):
    """``S2DDecoder``'s function, ``(B, 68, 3)`` mm -> ``(B, N, 3)`` mm, as a faster graph."""

    def __init__(self, s2d: nn.Module, *, vertex_major: bool = True, linear_first: str = "auto",
                 sum_mode: str = "gathers", fuse_up: bool | str = False, one_matmul: bool = False,
                 sum_op: bool = False):
        super().__init__()
        if linear_first not in ("auto", "all", "last", "none") or sum_mode not in ("auto", "gathers", "matmul"):
            raise ValueError(f"unknown option linear_first={linear_first!r} / sum_mode={sum_mode!r}")
        self.s2d, self.vertex_major, self.one_matmul = s2d, vertex_major, one_matmul or not vertex_major
        self.sum_op = sum_op
        fuse_at = {False: (), True: range(1, len(s2d.convs)), "last": (len(s2d.convs) - 1,)}[fuse_up]
        self.fused = [k in fuse_at and vertex_major and c.out_channels < c.in_channels for k, c in enumerate(s2d.convs)]
        for k, up in enumerate(s2d.ups):
            idx, w = up.up_idx.reshape(up.num_vertices, 3), up.up_w.reshape(up.num_vertices, 3)
            for j in range(3):
                self.register_buffer(f"ui{k}_{j}", idx[:, j].contiguous())
                shape = (-1, 1, 1) if vertex_major else (1, -1, 1)
                self.register_buffer(f"uw{k}_{j}", w[:, j].reshape(shape).contiguous())
        last = len(s2d.convs) - 1
        self.modes: list[str] = []  # per conv: "gather-first" | "gathers" | "matmul"
        for k, conv in enumerate(s2d.convs):
            first = {"auto": conv.out_channels < conv.in_channels, "all": True, "last": k == last,
                     "none": False}[linear_first]
            mode = "gather-first" if not first else (
                sum_mode if sum_mode != "auto" else ("matmul" if conv.out_channels <= 4 else "gathers"))
            self.modes.append(mode)
            v, s = conv.num_vertices, conv.length
            sp = conv.spiral_idx.reshape(v, s)
            if self.fused[k]:  # term (s, j): coarse row s*Vc + up_idx_j(sp[v, s]), weight up_w_j(sp[v, s])
                up = s2d.ups[k - 1]
                vc = s2d.convs[k - 1].num_vertices
                ui, uw = up.up_idx.reshape(-1, 3)[sp], up.up_w.reshape(-1, 3)[sp]  # (V, S, 3)
                self.register_buffer(f"fi{k}", (torch.arange(s).reshape(1, s, 1) * vc + ui).reshape(-1))
                self.register_buffer(f"fw{k}", uw.reshape(v, 1, s * 3).contiguous())
                self.modes[k] = "fused"
                continue
            rows = (sp * s + torch.arange(s)) if self.one_matmul else (torch.arange(s) * v + sp)  # (V, S)
            if mode == "gathers":  # row of Y for spiral position j
                for j in range(s):
                    self.register_buffer(f"si{k}_{j}", rows[:, j].contiguous())
            elif mode == "matmul":
                self.register_buffer(f"si{k}", rows.reshape(-1).contiguous())
                self.register_buffer(f"summer{k}", torch.eye(conv.out_channels).repeat(s, 1))

    # -------------------------------------------------------------------------------------------- layers
    def _gather(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        return x.index_select(0 if self.vertex_major else 1, idx)

    def _up(self, k: int, x: torch.Tensor) -> torch.Tensor:
        return _sum([self._gather(x, getattr(self, f"ui{k}_{j}")) * getattr(self, f"uw{k}_{j}") for j in range(3)],
                    self.sum_op)

    def _conv(self, k: int, x: torch.Tensor) -> torch.Tensor:
        conv, mode = self.s2d.convs[k], self.modes[k]
        v, s, cin, cout = conv.num_vertices, conv.length, conv.in_channels, conv.out_channels
        lin = conv.linear
        if mode == "gather-first":
            g = self._gather(x, conv.spiral_idx)
            g = g.reshape(v, s, -1, cin).transpose(1, 2).reshape(v, -1, s * cin) if self.vertex_major \
                else g.reshape(x.shape[0], v, s * cin)
            return torch.matmul(g, lin.weight.t()) + lin.bias
        if mode == "fused":  # x is the coarse level; Z_j = x W_j, then 3*S weighted rows per fine vertex
            w3 = lin.weight.reshape(cout, s, cin).permute(1, 2, 0)
            z = torch.matmul(x.reshape(1, -1, cin), w3).reshape(-1, x.shape[1] * cout)  # (S*Vc, B*cout)
            g = z.index_select(0, getattr(self, f"fi{k}")).reshape(v, 3 * s, -1)
            return torch.matmul(getattr(self, f"fw{k}"), g).reshape(v, x.shape[1], cout) + lin.bias
        if self.vertex_major and self.one_matmul:  # (V, B, S*cout) -> Transpose -> rows (V*S, B, cout)
            w = lin.weight.reshape(cout, s, cin).permute(2, 1, 0).reshape(cin, s * cout)
            b = x.shape[1]
            y = torch.matmul(x, w).reshape(v, b, s, cout).transpose(1, 2).reshape(v * s, b, cout)
        elif self.vertex_major:  # Y_j = x W_j as one broadcast MatMul: (S, V*B, cout) -> rows (S*V, B, cout)
            w3 = lin.weight.reshape(cout, s, cin).permute(1, 2, 0)  # (S, cin, cout)
            y = torch.matmul(x.reshape(1, -1, cin), w3).reshape(s * v, -1, cout)
        else:  # (B, V, S*cout) -> rows (B, V*S, cout)
            w = lin.weight.reshape(cout, s, cin).permute(2, 1, 0).reshape(cin, s * cout)  # Y[..., j*cout + o]
            y = torch.matmul(x, w).reshape(x.shape[0], v * s, cout)
        if mode == "gathers":
            return _sum([self._gather(y, getattr(self, f"si{k}_{j}")) for j in range(s)], self.sum_op) + lin.bias
        g = self._gather(y, getattr(self, f"si{k}"))
        g = g.reshape(v, s, -1, cout).transpose(1, 2).reshape(v, -1, s * cout) if self.vertex_major \
            else g.reshape(y.shape[0], v, s * cout)
        return torch.matmul(g, getattr(self, f"summer{k}")) + lin.bias

    def forward(self, landmark_displacement: torch.Tensor) -> torch.Tensor:
        m = self.s2d
        b = landmark_displacement.shape[0]
        x = m.fc(landmark_displacement.reshape(b, -1) / m.in_scale).reshape(b, m.sizes[-1], m.channels[0])
        if self.vertex_major:
            x = x.transpose(0, 1)  # (V, B, C)
        for k in range(len(m.convs) - 1):
            x = m.act(self._conv(k, x))
            if not self.fused[k + 1]:
                x = self._up(k, x)
        x = self._conv(len(m.convs) - 1, x) * m.out_scale
        return x.transpose(0, 1) if self.vertex_major else x
