"""S2D-Dec as a *fused* ONNX graph: the same function as :class:`training.s2d.decoder.S2DDecoder` with about
30 % of its FLOPs, no bias Adds and fewer bytes moved (what ``export.export_decoder`` writes).

Three foldings, exact up to float32 rounding (the folded weights are computed in float64):

* **first Linear into the first spiral conv.** ``fc`` and ``conv 1`` have no activation between them, so
  ``conv1(fc(x))`` is one affine map ``204 -> V_4 * C_1``: one Gemm (``1 / in_scale`` folded in).
* **each up-sampling into the next spiral conv.** Up-sampling is linear in the vertices and a spiral conv's
  Linear is linear in the channels, so they commute: with ``Z_s = h W_s`` on the *coarse* level
  (``W_s`` = the conv weight of spiral position ``s``; one broadcast MatMul for all ``S`` positions), the
  fine output is ``y[v] = b + sum_{s, j} up_w[sp[v, s], j] * Z_s[up_idx[sp[v, s], j]]``: a sparse matrix
  ``A_k`` (``V_fine x S * V_coarse``, <= ``3 S`` non-zeros per row, ~21-22 after dropping zero weights and
  merging repeats) times ``Z`` (``S * V_coarse`` rows of ``B * C_out``). ``out_scale`` is folded into the last level.
* **every bias into the weights, through a constant channel.** Each hidden level carries one extra channel
  that is exactly 1 (the first Gemm's bias puts 1 there, ``ELU(1) = 1``); the next level's weight row of
  that channel holds the bias (at spiral position 0) and a 1 that passes the constant on. It works because
  every up-sampling row sums to 1, so the terms of spiral position 0 of a fine vertex sum to 1
  (:func:`fuse` checks it). The graph has no Add: a bias Add on the ``(V, B, 3)`` output alone was 4-7 % of a run.

Layout: ``(V, C, B)`` inside the graph (vertex, channel, frame; frames last), so ``Z`` is one broadcast MatMul
per level, ``W^T (S * C_out, C_in) x h (V_coarse, C_in, B) -> (V_coarse, S * C_out, B)``, whose row
``c * S + s`` (coarse vertex ``c``, spiral position ``s``) is one contiguous ``(C_out, B)`` block for *all*
frames of the run: input ``(B, 68, 3)`` -> Gemm + ELU -> Transpose -> per level [MatMul ``Z``, sparse
product + ELU] -> ``(N, 3, B)`` -> Transpose -> ``(B, N, 3)``. It replaced (issue 13) the layout ``(V, B, C)``
(``Z_s = h W_s`` as ``S`` GEMMs of ``(V_coarse * B, C_in) x (C_in, C_out)``, rows ``s * V_coarse + c``, the
output reordered by one Gather of 3-float rows): side by side, 1 thread, 30 frames in runs of 16, median of
interleaved repeats (``python -m benchmarks.decoder_graphs``, ``fused_vbc`` vs ``fused``;
docs/results/decoder_graphs.json), 1.2-1.3x faster on the 5k and the 11k face: those GEMMs have ``N = C_out``
(3 on the last level) and ran at a fraction of the sgemm peak, and the ``(V, C_out, B)`` blocks need only a
Transpose at the end. ``fused_model(..., layout="vbc")`` still writes the old layout, for that comparison.

The sparse product ``A_k Z``: cut into blocks of about :data:`BLOCK` gathered floats per frame, each one
``Gather`` of its ``K_b`` rows per fine vertex (``K_b`` = the block's most terms, zero-weight padding) to
``(V_b, K_b, B * C_out)`` and one batched ``MatMul`` with its ``(V_b, 1, K_b)`` weights (+ the ELU, while the
block is in the caches); a ``Concat`` joins the blocks. The fine vertices of every level are sorted by their
number of terms (stable, so vertices of one count stay in mesh order), which makes the blocks' padding small;
the order is folded into the next level's row indices, and the last level's into one ``Gather`` of whole
vertices back to mesh order before the output Transpose (:attr:`FusedDecoder.output_rows`). In mesh order the
last level stored 22 % more terms than it has (zero-weight padding), sorted 1.7 %; side by side (issue 13,
``fused_mesh_order`` in ``python -m benchmarks.decoder_graphs``) the sorted graph decodes faster, most on the
smaller decoder whose last level is the largest share of the run (docs/results/decoder_graphs.json). Alternatives
measured and dropped (side by side with this graph, on the 5k and 11k faces): ``Mul`` +
``ReduceSum`` over either axis, one weighted ``Gather`` per term, ``FusedMatMul`` (transA), a dense ``A_k``
for the coarse levels, dense tiles of 2-16 fine vertices sharing their gathered rows, bias Adds instead of
the constant channel, one Gather + MatMul pair per level. Issue 13 goal 2 (5k face, and 11k where said; in
either layout): onnxruntime's ``SparseToDenseMatMul`` (contrib) with each ``A_k`` fed at run time as a CSR or COO
``SparseTensor`` (``run_with_ort_values``; a sparse *initializer* is made dense at load), for every level or
for any one of them: slower than the blocked Gathers at every level, ~2x in all (``sparse_fed`` in
``benchmarks.decoder_graphs``, :mod:`benchmarks.sparse_graph`, also in the ``(V, C, B)`` layout, 5k and 11k); ``Z`` of the last level as one GEMM
``(V*B, C_in) x (C_in, S*3)`` + Transpose; block-diagonal weights so that 2-8 fine vertices share one MatMul
(fewer, larger kernels); per-block output transposes + one Concat
instead of the output reorder; the ELU as ``Max(x, Exp(Min(x, 0)) - 1)`` (the ELU is ~15 % of a run: an
ablation without it; the four kernels took the same time); the first level as one dense MatMul (1-3 %, within
noise); onnxruntime's graph-optimisation levels, arena and memory-pattern options;
blocks of 4,000-24,000 floats (12,000 floats stays the best or within noise in the ``(V, C, B)`` layout too;
runs: :data:`DECODE_CHUNK`).

:func:`fuse` does the folding (numpy), :func:`reference_forward` evaluates the folded maths in float64
(tests), :func:`fused_model` writes the graph, :func:`flops_per_frame` counts its FLOPs.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: gathered floats per frame per Gather + MatMul pair (measured: 3,000-48,000 on the 5k and 11k faces; 6,000-24,000
#: within noise, one pair per level 2x slower)
BLOCK = 12000
#: the most frames per run, written to the decoder's ``decode_chunk`` metadata (the runtime splits a call into
#: as few runs as its workers allow, each padded to a multiple of 8 frames: ``session.balanced_runs``). One
#: 30-frame decode, 1 thread, CPU ms (``python -m benchmarks.decoder_graphs``, docs/results/decoder_graphs.json):
#: runs of 8 / 16 / 30 / 32 (padded) frames 26.8 / 20.3 / 18.6 / 18.2 on the 5,094-vertex face, 60.6 / 47.1 /
#: 43.7 / 43.2 on the 11,248-vertex one: each run has a fixed cost (~180 kernels, the last level's ~137,000
#: gathered rows), so fewer, larger runs; 48-64 frames a run were no faster per frame than 32
DECODE_CHUNK = 32
OPSET = 17
_ROW_SUM_TOL = 1e-5  # up-sampling rows must sum to 1 for the constant channel to stay 1


@dataclass
class FusedLevel:
    """One up-sampling folded into the next spiral conv: ``y = A (h W_s)_s`` (the bias is in ``weight``)."""

    weight: np.ndarray  # (S, C_in + 1, C_out [+ 1]) float64, Z_s = h @ weight[s]; +1: the constant channel
    rows: np.ndarray  # (V_fine, K) int64 into the S * V_coarse rows of Z (row s * V_coarse + c'), padded
    # (c' = where coarse vertex c sits in the previous level's output; output rows sorted by their number of
    # terms, see FusedDecoder.output_rows for the last level)
    values: np.ndarray  # (V_fine, K) float64, 0 in the padding
    num_coarse: int
    activation: bool  # ELU after (all but the last level), which also carries the constant channel

    @property
    def num_fine(self) -> int:
        return len(self.rows)

    @property
    def nnz(self) -> int:
        return int(np.count_nonzero(self.values))

    def blocks(self, block: int = BLOCK) -> list[tuple[int, int, int]]:
        """``(lo, hi, K_b)``: output rows ``lo:hi`` gathered as one block of ``K_b`` terms per row (the block's
        most; zero-weight padding), about ``block`` gathered floats per frame."""
        terms = np.count_nonzero(self.values, axis=1)
        cout = self.weight.shape[2]
        out, lo = [], 0
        while lo < self.num_fine:
            hi = min(self.num_fine, lo + max(8, block // (max(1, int(terms[lo])) * cout)))
            out.append((lo, hi, max(1, int(terms[lo:hi].max()))))
            lo = hi
        return out


@dataclass
class FusedDecoder:
    """The folded S2D-Dec: ``h_0 = ELU(x A_0 + b_0)`` on the coarsest level, then the fused levels."""

    first_weight: np.ndarray  # (L*3, V_coarsest * (C_1 + 1)) float64, 1 / in_scale folded in
    first_bias: np.ndarray  # (V_coarsest * (C_1 + 1),): the conv bias, and 1 in the constant channel
    num_coarsest: int
    levels: list[FusedLevel] = field(default_factory=list)
    elu_alpha: float = 1.0
    #: (N,) int: the last level's output row of each mesh vertex (its rows are sorted by their number of terms
    #: like the hidden levels'); None: the last level is in mesh order
    output_rows: np.ndarray | None = None

    @property
    def num_vertices(self) -> int:
        return self.levels[-1].num_fine if self.levels else self.num_coarsest


def _np(t) -> np.ndarray:
    return t.detach().cpu().double().numpy() if hasattr(t, "detach") else np.asarray(t, np.float64)


def _conv_weight(conv) -> np.ndarray:
    """A SpiralConv's Linear weight as (S, C_in, C_out) (its input is the spiral gather ``s * C_in + i``)."""
    w = _np(conv.linear.weight)  # (C_out, S * C_in)
    return w.reshape(conv.out_channels, conv.length, conv.in_channels).transpose(1, 2, 0)


def _with_constant(weight: np.ndarray, bias: np.ndarray, carry: bool) -> np.ndarray:
    """``weight`` (S, C_in, C_out) with the constant input channel (the bias, at spiral position 0) and, if
    ``carry``, the constant output channel (1 from the constant input at position 0)."""
    s, cin, cout = weight.shape
    out = np.zeros((s, cin + 1, cout + carry))
    out[:, :cin, :cout] = weight
    out[0, cin, :cout] = bias
    if carry:
        out[0, cin, cout] = 1.0
    return out


def _fold_level(conv, up, num_coarse: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows and values of ``A`` for ``conv(up(h))``, merged per (fine vertex, row), zeros dropped, padded."""
    v, s = conv.num_vertices, conv.length
    sp = conv.spiral_idx.cpu().numpy().reshape(v, s)
    ui = up.up_idx.cpu().numpy().reshape(-1, 3)[sp]  # (V, S, 3) coarse vertex
    uw = _np(up.up_w).reshape(-1, 3)[sp]  # (V, S, 3)
    if np.abs(uw[:, 0].sum(1) - 1.0).max() > _ROW_SUM_TOL:
        raise ValueError("fuse needs up-sampling rows that sum to 1 (the biases ride on a constant channel)")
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


def fuse(s2d, sort_last: bool = True) -> FusedDecoder:
    """Fold a (trained) ``S2DDecoder``'s weights into a :class:`FusedDecoder` (float64).

    ``sort_last=False`` keeps the last level in mesh order (no ``output_rows``): the graph before issue 13's
    sorted last level, kept for ``python -m benchmarks.decoder_graphs``' side-by-side timing."""
    import torch

    if not isinstance(s2d.act, torch.nn.ELU):
        raise ValueError(f"fuse expects ELU activations, got {type(s2d.act).__name__}")
    conv0 = s2d.convs[0]
    v4, c0, c1 = s2d.sizes[-1], s2d.channels[0], conv0.out_channels
    sp0 = conv0.spiral_idx.cpu().numpy().reshape(conv0.num_vertices, conv0.length)
    wfc = _np(s2d.fc.weight).reshape(v4, c0, -1) / float(s2d.in_scale)  # (V4, C0, L*3)
    bfc = _np(s2d.fc.bias).reshape(v4, c0)
    w0 = _conv_weight(conv0)  # (S, C0, C1)
    a0 = np.zeros((wfc.shape[-1], v4, c1 + 1))
    a0[:, :, :c1] = np.einsum("vsik,sio->kvo", wfc[sp0], w0)
    b0 = np.ones((v4, c1 + 1))
    b0[:, :c1] = np.einsum("vsi,sio->vo", bfc[sp0], w0) + _np(conv0.linear.bias)
    fused = FusedDecoder(a0.reshape(len(a0), -1), b0.reshape(-1), v4, elu_alpha=float(s2d.act.alpha))
    last = len(s2d.convs) - 1
    coarse_pos = np.arange(v4)  # where each coarse vertex sits in the previous level's output rows
    for k in range(1, last + 1):
        conv, up = s2d.convs[k], s2d.ups[k - 1]
        nc = s2d.convs[k - 1].num_vertices
        rows, vals = _fold_level(conv, up, nc)
        rows = (rows // nc) * nc + coarse_pos[rows % nc]  # into the previous level's (sorted) rows
        # rows sorted by their number of terms (tight blocks), the order folded into the next level's rows
        # (the last level's: into the output, ``output_rows``)
        order = (np.argsort(np.count_nonzero(vals, axis=1), kind="stable") if k < last or sort_last
                 else np.arange(len(vals)))
        coarse_pos = np.empty_like(order)
        coarse_pos[order] = np.arange(len(order))
        scale = float(s2d.out_scale) if k == last else 1.0
        weight = _with_constant(_conv_weight(conv) * scale, _np(conv.linear.bias) * scale, carry=k < last)
        fused.levels.append(FusedLevel(weight, rows[order], vals[order], nc, activation=k < last))
    fused.output_rows = coarse_pos if last > 0 and sort_last else None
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
        y = np.einsum("vk,bvko->bvo", lv.values, z[:, lv.rows])
        h = _elu(y, f.elu_alpha) if lv.activation else y
    return h if f.output_rows is None else h[:, f.output_rows]


def flops_per_frame(f: FusedDecoder, block: int = BLOCK) -> dict[str, int]:
    """FLOPs of one frame through the fused graph as :func:`fused_model` writes it: ``matmul`` (2 x MACs;
    the sparse products at their stored, block-padded entries) and ``elementwise`` (ELU; the integer index
    arithmetic of the output Gather is not counted)."""
    mm = 2 * f.first_weight.size
    ew = f.first_bias.size
    for lv in f.levels:
        s, cin, cout = lv.weight.shape
        mm += 2 * lv.num_coarse * s * cin * cout
        mm += 2 * sum((hi - lo) * k for lo, hi, k in lv.blocks(block)) * cout
        ew += lv.num_fine * cout if lv.activation else 0
    return {"matmul": int(mm), "elementwise": int(ew), "total": int(mm + ew)}


def fused_model(f: FusedDecoder, *, block: int = BLOCK, input_name: str = "landmark_displacement",
                output_name: str = "displacement", num_landmarks: int | None = None, layout: str = "vcb"):
    """The fused graph as an ``onnx.ModelProto`` (float32, int32 row indices, dynamic batch ``batch``).

    ``block``: gathered floats per frame per Gather + MatMul pair (smaller blocks keep the gathered rows in
    the caches between the two kernels, at the price of more kernels)."""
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
    if layout == "vcb":
        x = node("Transpose", [x], "h0_t", perm=[1, 0])  # (V4 * C1, B)
    else:
        x = node("Reshape", [x, const("h0_shape", np.array([-1, f.num_coarsest, c1]), np.int64)], "h0_bvc")
        x = node("Transpose", [x], "h0_vbc", perm=[1, 0, 2])
    for i, lv in enumerate(f.levels, start=1):
        s, cin, cout = lv.weight.shape
        nc = lv.num_coarse
        if layout == "vcb":  # Z[c, s * Cout + o, b] = sum_i W[s, i, o] h[c, i, b]: rows c * S + s
            x = node("Reshape", [x, const(f"vcb{i}", np.array([nc, cin, -1]), np.int64)], f"h{i - 1}_vcb")
            wt = lv.weight.transpose(0, 2, 1).reshape(s * cout, cin)
            z = node("MatMul", [const(f"W{i}", wt), x], f"z{i}")  # (Vc, S*Cout, B)
            rows = (lv.rows % nc) * s + lv.rows // nc
        else:
            x = node("Reshape", [x, const(f"flat{i}", np.array([-1, cin]), np.int64)], f"h{i - 1}_rows")
            z = node("MatMul", [x, const(f"W{i}", lv.weight)], f"z{i}")  # (S, Vc*B, Cout)
            rows = lv.rows
        z = node("Reshape", [z, const(f"zshape{i}", np.array([s * nc, -1]), np.int64)], f"z{i}_rows")
        parts = []  # per block: Gather (Vb, Kb, B*Cout) + MatMul (Vb, 1, Kb) -> (Vb, 1, B*Cout) [+ ELU, in cache]
        for j, (lo, hi, kb) in enumerate(lv.blocks(block)):
            g = node("Gather", [z, const(f"rows{i}_{j}", rows[lo:hi, :kb], np.int32)], f"g{i}_{j}", axis=0)
            p = node("MatMul", [const(f"vals{i}_{j}", lv.values[lo:hi, None, :kb]), g], f"a{i}_{j}")
            parts.append(node("Elu", [p], f"h{i}_{j}", alpha=f.elu_alpha) if lv.activation else p)
        x = parts[0] if len(parts) == 1 else node("Concat", parts, f"h{i}", axis=0)  # (V, 1, B*Cout)
    v = f.num_vertices
    if layout == "vcb":  # (V, 3, B) [-> mesh order] -> (B, V, 3)
        x = node("Reshape", [x, const("v3b", np.array([v, 3, -1]), np.int64)], "y_v3b")
        if f.output_rows is not None:
            x = node("Gather", [x, const("mesh_rows", f.output_rows, np.int32)], "y_mesh", axis=0)
        node("Transpose", [x], output_name, perm=[2, 0, 1])
    else:
        # (V, B, 3) -> (B, V, 3) as one Gather of 3-float rows (row v * B + b): faster than a Transpose here
        batch = node("Slice", [node("Shape", [input_name], "in_shape"), const("s0", np.array([0]), np.int64),
                               const("s1", np.array([1]), np.int64)], "batch")
        frames = node("Range", [const("r0", np.array(0), np.int64), node("Squeeze", [batch], "batch_scalar"),
                                const("r1", np.array(1), np.int64)], "frames")
        frames = node("Unsqueeze", [frames, const("u1", np.array([1]), np.int64)], "frames_col")  # (B, 1)
        rows = np.arange(v) if f.output_rows is None else f.output_rows  # each mesh vertex's output row
        index = node("Add", [node("Mul", [const("vertex", rows[None, :], np.int64), batch], "vertex_rows"),
                             frames], "out_rows")  # (B, V): v * B + b
        x = node("Reshape", [x, const("row3", np.array([-1, 3]), np.int64)], "y_rows")
        node("Gather", [x, index], output_name, axis=0)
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
