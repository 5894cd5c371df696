"""Landmark-exact decoding: a fixed correction that spreads the landmark residual smoothly over the face.

A decoder's output misses the landmark displacements it was given at the landmark vertices (the shipped
S2D-Dec by up to ~8 mm). ``landmark_fit.npz`` holds a fixed matrix ``weights`` (N, 68), made at build
time by :mod:`export.landmark_fit` from the bundle's face (screened harmonic weights of the mesh's
uniform Laplacian; each column is 1 at its landmark, 0 at the others, and fades smoothly in between),
and :meth:`LandmarkFit.apply` adds

    corrected = decoded + weights @ (target - decoded[landmarks])

so every landmark vertex lands on its target (``weights``' landmark rows are the identity) and the
vertices around it follow. One GEMM per chunk of frames; no scipy at run time. Used by the ``s2d`` and
``linear`` decoder kinds (:mod:`.decoders`) when the manifest names the file.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

from .errors import ModelError

LANDMARK_FIT_FILE = "landmark_fit.npz"
LANDMARK_FIT_FORMAT = "landmark-residual-weights-v1"
_VERTICES = 2048  # vertices per block of corrected_shapes


class LandmarkFit:
    """``weights`` (N, K) float32 spreading a (T, K, 3) landmark residual over N vertices."""

    def __init__(self, weights: np.ndarray, landmarks: np.ndarray):
        self.weights = np.ascontiguousarray(weights, np.float32)
        self.landmarks = np.asarray(landmarks, np.int64)
        if self.weights.ndim != 2 or self.weights.shape[1] != len(self.landmarks):
            raise ModelError(f"{LANDMARK_FIT_FILE}: weights must be (N, {len(self.landmarks)}), "
                             f"got {self.weights.shape}; rebuild the models")
        #: ``x @ weights^T`` on onnxruntime (a :class:`~.onnx_matmul.MatMulModel`, set by the decoder that
        #: uses :meth:`apply`, on its ``threads``); None: numpy, whose BLAS pool ignores ``threads``
        self.product = None

    def residual(self, dense: np.ndarray, landmark_displacement: np.ndarray) -> np.ndarray:
        """(T, K, 3) float32: the requested landmark displacements minus the decoded ones."""
        return (np.asarray(landmark_displacement, np.float32) - dense[:, self.landmarks]).astype(np.float32)

    def apply(self, dense: np.ndarray, landmark_displacement: np.ndarray) -> np.ndarray:
        """``dense`` (T, N, 3) corrected so its landmark vertices equal ``landmark_displacement`` (T, K, 3)."""
        dense = np.asarray(dense, np.float32)
        if not len(dense):
            return dense
        r = self.residual(dense, landmark_displacement)  # (T, K, 3)
        t, k, _ = r.shape
        rows = np.ascontiguousarray(r.transpose(0, 2, 1)).reshape(t * 3, k)  # (T*3, K)
        spread = rows @ self.weights.T if self.product is None else self.product(rows)  # (T*3, N)
        return dense + spread.reshape(t, 3, len(self.weights)).transpose(0, 2, 1)


    def corrected_shapes(self, flat: np.ndarray) -> np.ndarray:
        """Shapes ``flat`` (S, N * 3) with their own landmark residual spread: ``D_s - W D_s[landmarks]``, so a
        linear decode ``c D + W (x - (c D)[landmarks])`` is ``c D' + W x``."""
        shapes = np.asarray(flat, np.float32).reshape(len(flat), len(self.weights), 3)
        lm = shapes[:, self.landmarks].transpose(1, 0, 2).reshape(len(self.landmarks), -1)  # (K, S * 3)
        out = np.empty_like(shapes)
        for v in range(0, len(self.weights), _VERTICES):  # temporaries of a block of vertices, not of all
            block = slice(v, v + _VERTICES)
            spread = (self.weights[block] @ lm).reshape(-1, len(flat), 3).transpose(1, 0, 2)
            np.subtract(shapes[:, block], spread, out=out[:, block])
        return out.reshape(len(flat), -1)


def load_landmark_fit(path, data: bytes | None = None, landmarks: np.ndarray | None = None,
                      num_vertices: int | None = None) -> LandmarkFit:
    """The :class:`LandmarkFit` of ``landmark_fit.npz`` (``data``: its bytes, already read and checked);
    ``landmarks`` / ``num_vertices``: the decoder's, which the file must match."""
    try:
        with np.load(path if data is None else io.BytesIO(data), allow_pickle=False) as z:
            if str(z["format"]) != LANDMARK_FIT_FORMAT:
                raise ModelError(f"{path.name} is in format {z['format']}, this runtime reads {LANDMARK_FIT_FORMAT}")
            weights, lms = np.asarray(z["weights"]), np.asarray(z["landmarks"], np.int64)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ModelError(f"{path} is not a facemotion landmark fit ({exc}); rebuild the models") from None
    if (landmarks is not None and not np.array_equal(lms, landmarks)) or \
            (num_vertices is not None and len(weights) != num_vertices):
        raise ModelError(f"{LANDMARK_FIT_FILE} does not fit the decoder's face ({len(weights)} vertices) or "
                         "landmarks; rebuild the models together")
    return LandmarkFit(weights, lms)
