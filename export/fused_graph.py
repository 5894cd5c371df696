"""S2D-Dec as a *fused* ONNX graph: the same function as :class:`training.s2d.decoder.S2DDecoder` with about
30 % of its FLOPs and fewer bytes moved.

Two foldings, both exact up to float32 rounding (the folded weights are computed in float64):

* **first Linear into the first spiral conv.** ``fc`` and ``conv 1`` have no activation between them, so
  ``conv1(fc(x))`` is one affine map ``204 -> V_4 * C_1``: one Gemm (``A_0``, ``b_0``; ``1 / in_scale`` folded
  in).
* **each up-sampling into the next spiral conv.** Up-sampling is linear in the vertices and a spiral conv's
  Linear is linear in the channels, so they commute: with ``Z_s = h W_s`` on the *coarse* level
  (``W_s`` = the conv weight of spiral position ``s``, one broadcast MatMul for all ``S`` positions), the
  fine output is ``y[v] = b + sum_{s, j} up_w[sp[v, s], j] * Z_s[up_idx[sp[v, s], j]]``: a sparse matrix
  ``A_k`` (``V_fine x S * V_coarse``, <= ``3 S`` non-zeros per row, ~21-22 after dropping zero weights and
  merging repeats) times ``Z`` (``S * V_coarse x B * C_out``). ``out_scale`` is folded into the last level.

Layout: vertex-major ``(V, B, C)`` inside the graph, so a row of ``Z`` is one coarse vertex and spiral
position for *all* frames of the run (contiguous ``B * C_out`` floats): input ``(B, 68, 3)`` -> Gemm ->
Transpose -> per level [MatMul ``Z``, sparse product, + bias, ELU] -> Transpose -> ``(B, N, 3)``.

The sparse product ``A_k Z`` (``sparse=``):

* ``"gather"`` (standard ONNX): ``Gather`` the ``K`` rows of each fine vertex (``K`` = most non-zeros of a
  row, zero-weight padding) to ``(V, K, B * C_out)`` and a batched ``MatMul`` with the ``(V, 1, K)`` weights,
  in blocks of fine vertices (``block``, :data:`DEFAULT_BLOCK` gathered floats per frame) joined by a
  ``Concat``: a block's gathered rows are still in the caches when its MatMul reads them, which made the
  graph ~2x faster than one pair per level;
* ``"dense"`` (standard ONNX): one ``MatMul`` with ``A_k`` stored dense -- for the coarse levels, where the
  dense matrix is small, it is one kernel instead of two and moves less;
  (onnxruntime's contrib ``SparseToDenseMatMul`` would need no gathered copy, but onnxruntime densifies
  sparse initializers when it loads a model, so it only takes a sparse matrix fed at run time: not used.)
* ``"auto"``: ``dense`` where ``A_k`` has at most :data:`DENSE_MAX` entries, else ``gather``.

:func:`fuse` does the folding (numpy), :func:`reference_forward` evaluates the folded maths in float64
(tests), :func:`fused_model` writes the graph, :func:`flops_per_frame` counts its FLOPs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

DENSE_MAX = 50_000
#: gathered floats per frame per Gather + MatMul pair (measured: 8,000 is ~2x faster than one pair per level at
#: 8-16 frames per run on the 5k and 11k faces, docs/performance.md)
DEFAULT_BLOCK = 8000
#: frames per run the fused graph is fastest at (measured 4 / 8 / 16 / 30 on the 5k face: 56.7 / 44.3 / 35.0 /
#: 38.6 CPU ms per 30-frame transition, loaded machine); written to the decoder's ``decode_chunk`` metadata
DECODE_CHUNK = 16  # dense A_k up to 1.2 MB of float32 (the two coarsest levels of the 5k and 11k faces)
SPARSE_MODES = ("gather", "dense", "auto")
OPSET = 17


@dataclass
class FusedLevel:
    """One up-sampling folded into the next spiral conv: ``y = A (h W_s)_s + bias``."""

    weight: np.ndarray  # (S, C_in, C_out) float64, Z_s = h @ weight[s]
    bias: np.ndarray  # (C_out,) float64
    rows: np.ndarray  # (V_fine, K) int64 into the S * V_coarse rows of Z (row s * V_coarse + c), padded
    values: np.ndarray  # (V_fine, K) float64, 0 in the padding
    num_coarse: int
    activation: bool  # ELU after (all but the last level)

    @property
    def num_fine(self) -> int:
        return len(self.rows)

    @property
    def nnz(self) -> int:
        return int(np.count_nonzero(self.values))

    def dense(self) -> np.ndarray:
        """``A`` as a dense (V_fine, S * V_coarse) float64 matrix."""
        a = np.zeros((self.num_fine, self.weight.shape[0] * self.num_coarse))
        np.add.at(a, (np.repeat(np.arange(self.num_fine), self.rows.shape[1]), self.rows.reshape(-1)),
                  self.values.reshape(-1))
        return a


@dataclass
class FusedDecoder:
    """The folded S2D-Dec: ``h_0 = ELU(x A_0 + b_0)`` on the coarsest level, then the fused levels."""

    first_weight: np.ndarray  # (L*3, V_coarsest * C_1) float64, 1 / in_scale folded in
    first_bias: np.ndarray  # (V_coarsest * C_1,)
    num_coarsest: int
    levels: list[FusedLevel] = field(default_factory=list)
    elu_alpha: float = 1.0

    @property
    def num_vertices(self) -> int:
        return self.levels[-1].num_fine if self.levels else self.num_coarsest


def _np(t) -> np.ndarray:
    return t.detach().cpu().double().numpy() if hasattr(t, "detach") else np.asarray(t, np.float64)


def _conv_weight(conv) -> np.ndarray:
    """A SpiralConv's Linear weight as (S, C_in, C_out) (its input is the spiral gather ``s * C_in + i``)."""
    w = _np(conv.linear.weight)  # (C_out, S * C_in)
    return w.reshape(conv.out_channels, conv.length, conv.in_channels).transpose(1, 2, 0)


def _fold_level(conv, up, num_coarse: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and values of ``A`` for ``conv(up(h))``, merged per (fine vertex, row), zeros dropped, padded."""
    v, s = conv.num_vertices, conv.length
    sp = conv.spiral_idx.cpu().numpy().reshape(v, s)
    ui = up.up_idx.cpu().numpy().reshape(-1, 3)[sp]  # (V, S, 3) coarse vertex
    uw = _np(up.up_w).reshape(-1, 3)[sp]  # (V, S, 3)
    col = (np.arange(s)[None, :, None] * num_coarse + ui).reshape(v, -1)
    val = uw.reshape(v, -1)
    fine = np.repeat(np.arange(v), col.shape[1])
    keep = val.reshape(-1) != 0.0
    key = fine[keep] * (s * num_coarse) + col.reshape(-1)[keep]
    uniq, inv = np.unique(key, return_inverse=True)  # sorted: by fine vertex, then row
    merged = np.bincount(inv, weights=val.reshape(-1)[keep])
    r_fine, r_col = uniq // (s * num_coarse), uniq % (s * num_coarse)
    counts = np.bincount(r_fine, minlength=v)
    k = int(counts.max())
    slot = np.arange(len(uniq)) - np.repeat(np.cumsum(counts) - counts, counts)
    rows = np.zeros((v, k), np.int64)
    vals = np.zeros((v, k), np.float64)
    rows[r_fine, slot], vals[r_fine, slot] = r_col, merged
    return rows, vals


def fuse(s2d) -> FusedDecoder:
    """Fold a (trained) ``S2DDecoder``'s weights into a :class:`FusedDecoder` (float64)."""
    import torch

    if not isinstance(s2d.act, torch.nn.ELU):
        raise ValueError(f"fuse expects ELU activations, got {type(s2d.act).__name__}")
    conv0 = s2d.convs[0]
    v4, c0 = s2d.sizes[-1], s2d.channels[0]
    sp0 = conv0.spiral_idx.cpu().numpy().reshape(conv0.num_vertices, conv0.length)
    wfc = _np(s2d.fc.weight).reshape(v4, c0, -1) / float(s2d.in_scale)  # (V4, C0, L*3)
    bfc = _np(s2d.fc.bias).reshape(v4, c0)
    w0 = _conv_weight(conv0)  # (S, C0, C1)
    a0 = np.einsum("vsik,sio->kvo", wfc[sp0], w0).reshape(wfc.shape[-1], -1)
    b0 = (np.einsum("vsi,sio->vo", bfc[sp0], w0) + _np(conv0.linear.bias)).reshape(-1)
    fused = FusedDecoder(a0, b0, v4, elu_alpha=float(s2d.act.alpha))
    last = len(s2d.convs) - 1
    for k in range(1, last + 1):
        conv, up = s2d.convs[k], s2d.ups[k - 1]
        nc = s2d.convs[k - 1].num_vertices
        rows, vals = _fold_level(conv, up, nc)
        scale = float(s2d.out_scale) if k == last else 1.0
        fused.levels.append(FusedLevel(_conv_weight(conv) * scale, _np(conv.linear.bias) * scale, rows, vals,
                                       nc, activation=k < last))
    return fused


def _elu(x: np.ndarray, alpha: float) -> np.ndarray:
    return np.where(x > 0, x, alpha * np.expm1(np.minimum(x, 0.0)))


def reference_forward(f: FusedDecoder, landmark_displacement: np.ndarray) -> np.ndarray:
    """The folded maths in float64 numpy: (B, L, 3) mm -> (B, N, 3) mm."""
    x = np.asarray(landmark_displacement, np.float64)
    b = len(x)
    h = _elu(x.reshape(b, -1) @ f.first_weight + f.first_bias, f.elu_alpha).reshape(b, f.num_coarsest, -1)
    for lv in f.levels:
        z = np.einsum("bci,sio->bsco", h, lv.weight).reshape(b, -1, lv.weight.shape[2])  # rows s * Vc + c
        y = np.einsum("vk,bvko->bvo", lv.values, z[:, lv.rows]) + lv.bias
        h = _elu(y, f.elu_alpha) if lv.activation else y
    return h


def _mode(lv: FusedLevel, sparse: str) -> str:
    if sparse not in SPARSE_MODES:
        raise ValueError(f"unknown sparse mode {sparse!r}; use one of {', '.join(SPARSE_MODES)}")
    if sparse != "auto":
        return sparse
    return "dense" if lv.num_fine * lv.weight.shape[0] * lv.num_coarse <= DENSE_MAX else "gather"


def flops_per_frame(f: FusedDecoder, sparse: str = "auto") -> dict[str, int]:
    """FLOPs of one frame through the fused graph: matmul (2 x MACs, the sparse products at their stored
    entries: padded K for gather, all for dense) and element-wise (bias, ELU)."""
    mm = 2 * f.first_weight.size
    ew = f.first_bias.size * 2
    for lv in f.levels:
        s, cin, cout = lv.weight.shape
        mm += 2 * lv.num_coarse * s * cin * cout
        stored = lv.rows.size if _mode(lv, sparse) == "gather" else lv.num_fine * s * lv.num_coarse
        mm += 2 * stored * cout
        ew += lv.num_fine * cout * (2 if lv.activation else 1)
    return {"matmul": int(mm), "elementwise": int(ew), "total": int(mm + ew)}


def fused_model(f: FusedDecoder, *, sparse: str = "auto", block: int | None = DEFAULT_BLOCK,
                input_name: str = "landmark_displacement", output_name: str = "displacement",
                num_landmarks: int | None = None):
    """The fused graph as an ``onnx.ModelProto`` (float32, int64 indices, dynamic batch ``batch``).

    ``block``: gathered floats per frame per Gather + MatMul pair in ``gather`` levels (``block / (K * C_out)``
    fine vertices; None: one pair per level); smaller blocks keep the gathered rows in the caches between the
    two kernels, at the price of more kernels."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits: list = []
    nodes: list = []

    def const(name: str, value: np.ndarray, dtype=np.float32) -> str:
        inits.append(numpy_helper.from_array(np.ascontiguousarray(value, dtype=dtype), name))
        return name

    def node(op: str, inputs: list[str], out: str, **attrs) -> str:
        nodes.append(helper.make_node(op, inputs, [out], name=out, **attrs))
        return out

    k_in = f.first_weight.shape[0]
    lm = num_landmarks or k_in // 3
    c1 = f.first_bias.size // f.num_coarsest
    x = node("Reshape", [input_name, const("flat_shape", np.array([-1, k_in]), np.int64)], "x_flat")
    x = node("Gemm", [x, const("A0", f.first_weight), const("b0", f.first_bias)], "y0")
    x = node("Elu", [x], "h0", alpha=f.elu_alpha)
    x = node("Reshape", [x, const("h0_shape", np.array([-1, f.num_coarsest, c1]), np.int64)], "h0_bvc")
    x = node("Transpose", [x], "h0_vbc", perm=[1, 0, 2])
    for i, lv in enumerate(f.levels, start=1):
        s, cin, cout = lv.weight.shape
        mode = _mode(lv, sparse)
        x = node("Reshape", [x, const(f"flat{i}", np.array([-1, cin]), np.int64)], f"h{i - 1}_rows")
        z = node("MatMul", [x, const(f"W{i}", lv.weight)], f"z{i}")  # (S, Vc*B, Cout)
        z = node("Reshape", [z, const(f"zshape{i}", np.array([s * lv.num_coarse, -1]), np.int64)], f"z{i}_rows")
        if mode == "gather":  # per block of fine vertices: Gather (Vb, K, B*Cout) + MatMul (Vb, 1, K) -> (Vb, 1, B*Cout)
            parts = []
            step = max(8, block // (lv.rows.shape[1] * cout)) if block else lv.num_fine
            for j, lo in enumerate(range(0, lv.num_fine, step)):
                hi = min(lv.num_fine, lo + step)
                g = node("Gather", [z, const(f"rows{i}_{j}", lv.rows[lo:hi], np.int64)], f"g{i}_{j}", axis=0)
                parts.append(node("MatMul", [const(f"vals{i}_{j}", lv.values[lo:hi, None, :]), g], f"a{i}_{j}"))
            y = parts[0] if len(parts) == 1 else node("Concat", parts, f"a{i}", axis=0)
        else:
            y = node("MatMul", [const(f"A{i}", lv.dense()), z], f"a{i}")  # (Vf, B*Cout)
        y = node("Reshape", [y, const(f"yshape{i}", np.array([lv.num_fine, -1, cout]), np.int64)], f"a{i}_vbc")
        y = node("Add", [y, const(f"bias{i}", lv.bias)], f"y{i}")
        x = node("Elu", [y], f"h{i}", alpha=f.elu_alpha) if lv.activation else y
    node("Transpose", [x], output_name, perm=[1, 0, 2])
    graph = helper.make_graph(
        nodes, "s2d_fused",
        [helper.make_tensor_value_info(input_name, TensorProto.FLOAT, ["batch", lm, 3])],
        [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, ["batch", f.num_vertices, 3])],
        initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="facemotion.export.fused_graph")
    model.ir_version = 8
    onnx.checker.check_model(model, full_check=True)
    return model
