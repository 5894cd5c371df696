"""The ``linear`` kind's decode with its landmark fit, ``c D' + W x + base``, as one onnxruntime run per
block of vertices.

:class:`~.decoders.LinearDecoder` with a landmark fit computes, per frame, the dense frame

    y = c D' + W x + base      (c: the 52 coefficients, D' (52, 3N) the corrected shapes,
                                W (N, K) the spread weights, x (K, 3) the landmark displacements)

(:meth:`~.landmark_fit.LandmarkFit.corrected_shapes`). :class:`LinearFitModel` cuts the vertices into
fixed blocks of :data:`VERTEX_BLOCK` and runs, per block, one five-node graph

    Gemm(c, D'_block, base_block) + Reshape(Transpose(MatMul(x^T (T, 3, K), W_block^T (K, V)), [0, 2, 1]))

so the product, the landmark spread, the transpose to ``(V, 3)`` order and the base are one kernel
sequence on one worker (the GIL is released for all of it) and the block's rows land in the output once.
The blocks run on ``workers`` concurrent single-threaded runs
(:meth:`~facemotion_runtime.session.OnnxModel.run_tasks`) and do not depend on the worker count, so
neither does the output (bit-identical for every ``threads``). The matrices are graph *inputs* (fed a
block at each run; onnxruntime reads them in place, nothing is kept pre-packed).
"""

from __future__ import annotations

import numpy as np

from .mesh_io import check_decoded
from .onnx_matmul import BytesModel
from .onnx_proto import int64_tensor, model_bytes, node, value_info

VERTEX_BLOCK = 1024  # vertices per run: ~0.6 MB of D', ~0.3 MB of W and ~0.4 MB of output per 30 frames


def linear_fit_model_bytes(shapes: int, landmarks: int) -> bytes:
    """The ONNX model of one vertex block: inputs ``c`` (batch, shapes), ``x`` (batch, 3, landmarks),
    ``shapes`` (shapes, cols), ``spread`` (landmarks, verts), ``offset`` (cols,) with cols = 3 verts;
    output ``y`` (batch, cols) float32."""
    nodes = [node("Gemm", ["c", "shapes", "offset"], ["product"], "product"),
             node("MatMul", ["x", "spread"], ["spread_kv"], "spread"),  # (batch, 3, verts)
             node("Transpose", ["spread_kv"], ["spread_vk"], "spread_to_vertices", perm=[0, 2, 1]),
             node("Reshape", ["spread_vk", "rows"], ["spread_flat"], "spread_rows"),
             node("Add", ["product", "spread_flat"], ["y"], "frames")]
    inputs = [value_info("c", ["batch", shapes]), value_info("x", ["batch", 3, landmarks]),
              value_info("shapes", [shapes, "cols"]), value_info("spread", [landmarks, "verts"]),
              value_info("offset", ["cols"])]
    return model_bytes("linear_landmark_fit", nodes, inputs, [value_info("y", ["batch", "cols"])],
                       [int64_tensor("rows", [0, -1])])


class LinearFitModel:
    """``c @ shapes + spread @ x + offset`` (float32) per frame, one onnxruntime run per block of vertices.

    ``shapes`` (S, 3N) (the corrected shapes ``D'``), ``spread`` (N, K) (the landmark fit's weights);
    both are cut once into contiguous blocks of :data:`VERTEX_BLOCK` vertices (the source arrays are not
    kept).
    """

    def __init__(self, shapes: np.ndarray, spread: np.ndarray, workers: int = 1, providers=None,
                 block: int = VERTEX_BLOCK, name: str = "linear_landmark_fit.onnx"):
        shapes = np.asarray(shapes, np.float32)
        spread = np.asarray(spread, np.float32)
        n, k = spread.shape
        if shapes.ndim != 2 or shapes.shape[1] != 3 * n:
            raise ValueError(f"shapes must be (S, {3 * n}) for a ({n}, {k}) spread, got {shapes.shape}")
        self.num_vertices, self.num_landmarks, self.num_shapes = n, k, shapes.shape[0]
        self.vertices = [slice(a, min(a + block, n)) for a in range(0, n, max(1, int(block)))]
        self.shape_blocks = [np.ascontiguousarray(shapes[:, 3 * v.start:3 * v.stop]) for v in self.vertices]
        self.spread_blocks = [np.ascontiguousarray(spread[v].T) for v in self.vertices]
        self._zeros = np.zeros(3 * n, np.float32)
        self.model = BytesModel(linear_fit_model_bytes(self.num_shapes, k), name, workers, providers)

    @property
    def workers(self) -> int:
        return self.model.workers

    def __call__(self, c: np.ndarray, x: np.ndarray, offset: np.ndarray | None = None,
                 check: str | None = None) -> np.ndarray:
        """Frames (T, 3N) float32 of coefficients ``c`` (T, S), landmark displacements ``x`` (T, K, 3) and
        ``offset`` (3N,) (None: zeros, the displacements themselves). ``check``: the source to name when a
        block is not finite or beyond the coordinate bound (:func:`~.mesh_io.check_decoded`, run by the
        block's worker); None: unchecked."""
        c = np.ascontiguousarray(np.atleast_2d(c), dtype=np.float32)
        xt = np.ascontiguousarray(np.asarray(x, np.float32).transpose(0, 2, 1))  # (T, 3, K)
        add = self._zeros if offset is None else np.asarray(offset, np.float32).reshape(-1)
        out = np.empty((len(c), 3 * self.num_vertices), np.float32)
        if not len(c):
            return out

        def task(i: int) -> None:
            v = self.vertices[i]
            cols = slice(3 * v.start, 3 * v.stop)
            block = self.model.run(None, {"c": c, "x": xt, "shapes": self.shape_blocks[i],
                                          "spread": self.spread_blocks[i], "offset": add[cols]})[0]
            if check is not None:
                check_decoded(block, check)
            out[:, cols] = block

        self.model.run_tasks(task, len(self.vertices))
        return out
