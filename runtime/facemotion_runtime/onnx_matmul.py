"""The rig evaluation ``weights @ shapes`` as onnxruntime runs: an in-memory ONNX ``MatMul``, no onnx package.

numpy's ``(T, 52) @ (52, 3N)`` goes to the BLAS library's own thread pool, which a process shares and
which ``FaceMotion.load(threads=N)`` does not govern (with one requested thread it still used every
core, and its workers spin after each call); for this shape it also ran several times slower than
onnxruntime's MLAS kernel. :class:`MatMulModel` builds a one-node model ``y = x @ W`` whose ``W`` is a graph
*input* (fed from a block of the matrix at each run: onnxruntime reads it in place, nothing is kept
pre-packed) and runs it on ``workers`` concurrent single-threaded runs, one per block of columns
(:meth:`~facemotion_runtime.session.OnnxModel.run_tasks`, as the S2D decoder's frame chunks); the
blocks do not depend on the thread count, so neither does the output.

:func:`matmul_model_bytes` writes the model's protobuf bytes by hand (:mod:`.onnx_proto`); the test suite
checks them with the onnx package. :class:`BytesModel` is the session of such in-memory bytes.
"""

from __future__ import annotations

import numpy as np

from .mesh_io import check_decoded
from .onnx_proto import model_bytes, node, value_info
from .session import OnnxModel

BLOCK_BYTES = 1 << 20  # about this much of the matrix per run (52 x 5,041 float32 columns)


def matmul_model_bytes(rows: int) -> bytes:
    """An ONNX model ``y = MatMul(x, W)``: inputs ``x`` (batch, rows) and ``W`` (rows, cols) float32."""
    return model_bytes("rig_evaluation", [node("MatMul", ["x", "W"], ["y"], "rig_matmul")],
                       [value_info("x", ["batch", rows]), value_info("W", [rows, "cols"])],
                       [value_info("y", ["batch", "cols"])])


class BytesModel(OnnxModel):
    """An :class:`OnnxModel` of bytes built in memory (nothing read from disk, no manifest entry)."""

    def __init__(self, data: bytes, name: str, workers: int, providers=None):
        super().__init__(name, providers, 1, workers=workers)
        self._data = data

    def _read(self) -> bytes:
        return self._data


class MatMulModel:
    """``x @ matrix`` (float32) by onnxruntime: one run per block of the matrix's columns, ``workers`` at once.

    The columns are cut into fixed blocks of about :data:`BLOCK_BYTES` of the matrix (contiguous copies,
    made once), independent of ``workers``: every run takes all rows of ``x`` and one block, so each
    output value comes from the same kernel call whatever the thread count (bit-identical), and the
    matrix is packed for the kernel once per call in all, not once per frame chunk.
    """

    def __init__(self, matrix: np.ndarray, workers: int = 1, providers=None, name: str = "rig_matmul.onnx"):
        matrix = np.asarray(matrix, dtype=np.float32)
        rows, cols = matrix.shape
        step = max(64, BLOCK_BYTES // (4 * max(rows, 1)))
        self.columns = [slice(j, min(j + step, cols)) for j in range(0, cols, step)]
        self.blocks = [np.ascontiguousarray(matrix[:, c]) for c in self.columns]
        self.shape = (rows, cols)
        self.model = BytesModel(matmul_model_bytes(rows), name, workers, providers)

    @property
    def workers(self) -> int:
        return self.model.workers

    def __call__(self, x: np.ndarray, offset: np.ndarray | None = None, check: str | None = None) -> np.ndarray:
        """``x`` (T, rows) @ the matrix (+ ``offset`` (cols,), added in float32 by the same worker) -> (T, cols)
        float32. ``check``: the source to name when a block is not finite or beyond the coordinate bound
        (:func:`~.mesh_io.check_decoded`, run by the block's worker); None: unchecked."""
        x = np.ascontiguousarray(np.atleast_2d(x), dtype=np.float32)
        out = np.empty((len(x), self.shape[1]), np.float32)
        if not len(x):
            return out
        add = None if offset is None else np.asarray(offset, dtype=np.float32).reshape(-1)

        def task(i: int) -> None:
            cols = self.columns[i]
            block = self.model.run(None, {"x": x, "W": self.blocks[i]})[0]
            if add is not None:
                block += add[cols]
            if check is not None:
                check_decoded(block, check)
            out[:, cols] = block

        self.model.run_tasks(task, len(self.blocks))
        return out
