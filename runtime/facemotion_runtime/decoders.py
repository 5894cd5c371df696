"""One decoder contract, three kinds: landmark displacements (T, 68, 3) mm -> dense displacements (T, N, 3) mm.

* ``s2d``: S2D-Dec, the ONNX graph ``decoder.onnx`` (the paper's decoder);
* ``linear``: a fitted linear map ``linear.npz``: coefficients = landmark displacement (204,) @ ``map``
  (204, 52), dense = coefficients @ the face's 52 ARKit shapes (the rig's shapes are the basis; the
  map is fitted by least squares on the training frames, unbounded coefficients);
* ``rig``: ARKit weights in [0, 1] solved from the landmarks by bounded least squares
  (:mod:`.arkit_solve`) drive the face's shapes (``rig.npz``, :class:`~.arkit_rig.ArkitRig`).

Every kind also gives the frames' ARKit weights (:meth:`Decoder.blendshapes`, (T, 52) float32 in
[0, 1]) when the bundle has ``rig.npz``: ``rig`` returns its own weights; ``s2d`` and ``linear`` solve them
from their dense output or from the landmarks, whichever the bundle's build measured as closer to the
true weights (manifest ``decoders.kinds.<kind>.blendshapes``: ``"dense"`` or ``"landmarks"``).

The manifest's ``decoders`` section says which kinds a bundle has and which is its default::

    "decoders": {"default": "rig",
                 "kinds": {"s2d": {"file": "decoder.onnx", "blendshapes": "dense"},
                           "linear": {"file": "linear.npz", "blendshapes": "dense"},
                           "rig": {"file": "rig.npz", "ridge": 0.01, "unseen": ["tongueOut", ...]}},
                 "scores": {...}}

A bundle without the section has the ``s2d`` kind only (and no blendshapes).

Two fixed refinements follow the decode (:meth:`Decoder.refine`), each only where the kind's manifest
entry asks for it: ``"smooth": {"iterations": k, "step": s}`` (k explicit uniform-Laplacian steps,
:class:`~.surface_smooth.MeshLaplacian`: S2D-Dec's fields are rougher than real expressions), then
``"landmark_fit": "landmark_fit.npz"`` (:class:`~.landmark_fit.LandmarkFit`: the landmark vertices
land exactly on the requested landmark displacements, the residual spread smoothly around them).
``rig`` has neither: it keeps the residual of its bounded solve.
"""

from __future__ import annotations

import numpy as np

from .arkit_names import ARKIT_INDEX, ARKIT_NAMES
from .arkit_rig import ArkitRig
from .arkit_solve import BoundedLeastSquares
from .errors import ModelError
from .landmark_fit import LandmarkFit
from .linear_fit_model import LinearFitModel
from .mesh_io import check_decoded
from .motion import displace
from .onnx_matmul import MatMulModel
from .surface_smooth import MeshLaplacian

DECODER_KINDS = ("s2d", "linear", "rig")
RIG_FILE = "rig.npz"
LINEAR_FILE = "linear.npz"
LINEAR_FORMAT = "landmark-to-arkit-coefficients-v1"
DECODE_CHUNK = 4
_GRAM_VERTICES = 2048  # vertices per block of the landmark gram's float64 sums


def decoders_spec(manifest: dict) -> dict:
    """The manifest's ``decoders`` section (``{"default": "s2d", "kinds": {"s2d": {...}}}`` if absent)."""
    spec = manifest.get("decoders") or {"default": "s2d", "kinds": {"s2d": {"file": "decoder.onnx"}}}
    kinds = spec.get("kinds", {})
    if spec.get("default") not in kinds or any(k not in DECODER_KINDS for k in kinds):
        raise ModelError(f"manifest.json: decoders section names kinds {sorted(kinds)} / default "
                         f"{spec.get('default')!r}; valid kinds are {', '.join(DECODER_KINDS)}; rebuild the models")
    return spec


class Decoder:
    """Base of the three kinds: ``kind``, :meth:`decode`, :meth:`blendshapes`."""

    kind = ""

    def __init__(self, rig: ArkitRig | None, landmarks: np.ndarray, settings: dict | None = None,
                 landmark_fit: LandmarkFit | None = None, laplacian: MeshLaplacian | None = None):
        self.rig = rig
        self.landmarks = np.asarray(landmarks, np.int64)
        self.settings = dict(settings or {})
        #: the refinements of :meth:`refine` (None: that step is off)
        self.landmark_fit, self.laplacian = landmark_fit, laplacian
        self._landmark_solver: BoundedLeastSquares | None = None
        self._dense_solver: BoundedLeastSquares | None = None
        #: the rig evaluation ``weights @ shapes`` (:class:`~.onnx_matmul.MatMulModel`: ``threads``
        #: concurrent single-threaded runs); None: numpy (:meth:`ArkitRig.evaluate`)
        self.matmul: MatMulModel | None = None
        #: the dense weights' right-hand side ``dense @ shapes^T`` on onnxruntime (built on first use, on
        #: ``threads`` workers and ``providers`` as the bundle's other products); numpy's BLAS pool would
        #: use every core whatever ``threads`` says
        self.threads, self.providers = 1, None
        self._projection: MatMulModel | None = None

    def evaluate(self, weights: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """Dense displacements (T, N, 3) float32 of ARKit weights / coefficients (T, 52) on the rig's shapes;
        with ``base`` (N, 3), the frames ``base + displacements`` (:func:`~.motion.displace`) instead, checked
        as :meth:`decode_onto` says (by the product's workers, block by block)."""
        rig = self._need_rig()
        if self.matmul is None:
            d = rig.evaluate(weights)
            return d if base is None else self._checked(displace(base, d))
        offset = None if base is None else np.asarray(base, np.float32).reshape(-1)
        return self.matmul(weights, offset, None if base is None else self.source).reshape(-1, rig.num_vertices, 3)

    @property
    def source(self) -> str:
        """How errors name this decoder."""
        return f"the {self.kind} decoder"

    def _checked(self, frames: np.ndarray) -> np.ndarray:
        check_decoded(frames, self.source)
        return frames

    def refine(self, dense: np.ndarray, landmark_displacement: np.ndarray) -> np.ndarray:
        """The fixed steps after the decode: smoothing (``settings["smooth"]``, with a :attr:`laplacian`),
        then the landmark fit (with a :attr:`landmark_fit`)."""
        smooth = self.settings.get("smooth") or {}
        if self.laplacian is not None and int(smooth.get("iterations", 0)) > 0:
            dense = self.laplacian.smooth(dense, int(smooth["iterations"]), float(smooth.get("step", 1.0)))
        if self.landmark_fit is not None:
            dense = self.landmark_fit.apply(dense, landmark_displacement)
        return dense

    # ------------------------------------------------------------------------------------- solvers
    def landmark_solver(self) -> BoundedLeastSquares:
        """Bounded least squares from landmark displacements (204 rows) to the 52 weights."""
        if self._landmark_solver is None:
            self._landmark_solver = landmark_solver(self._need_rig(), self.settings)
        return self._landmark_solver

    def dense_solver(self) -> BoundedLeastSquares:
        """Bounded least squares from dense displacements to the weights, on its normal equations only (the
        (N * 3, 52) design is not kept: it would double the shapes' memory in float64)."""
        if self._dense_solver is None:
            rig = self._need_rig()
            self._dense_solver = BoundedLeastSquares.from_gram(rig.dense_gram(), fixed_zero=~rig.present)
        return self._dense_solver

    def _need_rig(self) -> ArkitRig:
        if self.rig is None:
            raise ModelError(f"this bundle has no {RIG_FILE}, so it gives no ARKit weights; "
                             "rebuild the models with python -m export.build_default_models")
        return self.rig

    def weights_from_dense(self, dense: np.ndarray) -> np.ndarray:
        """ARKit weights (T, 52) from dense displacements (T, N, 3) (normal equations in float32 GEMM)."""
        solver = self.dense_solver()
        flat = np.asarray(dense, np.float32).reshape(len(dense), -1)
        if self._projection is None:
            self._projection = MatMulModel(self._need_rig().flat[solver.free].T, workers=self.threads,
                                           providers=self.providers, name="dense_projection.onnx")
        return solver.solve_normal(self._projection(flat).astype(np.float64))

    def weights_from_landmarks(self, landmark_displacement: np.ndarray) -> np.ndarray:
        d = np.asarray(landmark_displacement, np.float64)
        return self.landmark_solver().solve(d.reshape(len(d), -1))

    # ------------------------------------------------------------------------------------- contract
    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        """Dense displacements (T, N, 3) float32 mm from landmark displacements (T, 68, 3) mm."""
        raise NotImplementedError

    def decode_frames(self, landmark_displacement: np.ndarray,
                      chunk: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(dense (T, N, 3), ARKit weights (T, 52) or None) of landmark displacements (T, 68, 3)."""
        dense = self.decode(landmark_displacement, chunk)
        return dense, self.blendshapes(landmark_displacement, dense)

    def decode_onto(self, base: np.ndarray, landmark_displacement: np.ndarray,
                    chunk: int | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """(frames ``base + dense`` (T, N, 3) float32, ARKit weights or None): :meth:`decode_frames` played
        on the neutral ``base`` (N, 3). The frames are checked finite and within the coordinate bound
        (:func:`~.mesh_io.check_decoded`: :class:`ModelError` otherwise), so the API's sequences need not
        scan them again; the ``linear`` and ``rig`` kinds check each block in the worker that computes it."""
        dense, weights = self.decode_frames(landmark_displacement, chunk)
        if dense.dtype == np.float32 and dense.base is None and dense.flags.writeable and dense.flags.c_contiguous:
            return self._checked(np.add(dense, np.asarray(base, np.float32), out=dense)), weights  # in place
        return self._checked(displace(base, dense)), weights

    def blendshapes(self, landmark_displacement: np.ndarray, dense: np.ndarray) -> np.ndarray | None:
        """ARKit weights (T, 52) float32 in [0, 1] of frames already decoded to ``dense`` (None: no rig)."""
        if self.rig is None:
            return None
        if self.settings.get("blendshapes", "dense") == "landmarks":
            return self.weights_from_landmarks(landmark_displacement)
        return self.weights_from_dense(dense)


def landmark_solver(rig: ArkitRig, settings: dict) -> BoundedLeastSquares:
    """The landmark -> weights solver of ``settings`` (``ridge``; ``unseen``: shapes pinned to 0)."""
    fixed = ~rig.present.copy()
    for name in settings.get("unseen", []):
        if name not in ARKIT_INDEX:
            raise ModelError(f"manifest.json: unknown ARKit shape {name!r} in decoders.rig.unseen; rebuild the models")
        fixed[ARKIT_INDEX[name]] = True
    return BoundedLeastSquares(rig.landmark_design(), ridge=float(settings.get("ridge", 0.0)), fixed_zero=fixed)


class S2dDecoder(Decoder):
    """S2D-Dec through onnxruntime, ``chunk`` frames per run."""

    kind = "s2d"

    def __init__(self, model, rig: ArkitRig | None, landmarks: np.ndarray, settings: dict | None = None,
                 chunk: int = DECODE_CHUNK, landmark_fit: LandmarkFit | None = None,
                 laplacian: MeshLaplacian | None = None):
        super().__init__(rig, landmarks, settings, landmark_fit, laplacian)
        self.model, self.chunk = model, max(1, int(chunk))

    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        d = np.asarray(landmark_displacement, np.float32)
        step = max(1, int(chunk or self.chunk))
        if not len(d):
            return np.zeros((0, self.rig.num_vertices if self.rig else 0, 3), np.float32)
        return self.refine(self.model.run_chunks("landmark_displacement", d, step), d)  # ``threads`` runs at once


class LinearDecoder(Decoder):
    """Unbounded coefficients ``landmarks @ map`` on the face's 52 ARKit shapes."""

    kind = "linear"

    def __init__(self, rig: ArkitRig, coefficient_map: np.ndarray, landmarks: np.ndarray,
                 settings: dict | None = None, landmark_fit: LandmarkFit | None = None):
        super().__init__(rig, landmarks, settings, landmark_fit)
        self.map = np.asarray(coefficient_map, np.float32)
        if self.map.shape != (3 * len(self.landmarks), len(ARKIT_NAMES)):
            raise ModelError(f"{LINEAR_FILE}: map must be ({3 * len(self.landmarks)}, 52), got {self.map.shape}")
        self._gram_full: np.ndarray | None = None
        self._gram_fit: np.ndarray | None = None
        self._landmark_deltas: np.ndarray | None = None
        #: with a landmark fit: ``c D' + W x + base`` on onnxruntime, one run per block of vertices on
        #: ``threads`` workers (:class:`~.linear_fit_model.LinearFitModel`; set by :func:`~.decoder_open.open_decoder`;
        #: None: numpy, the benchmark's old-behaviour check)
        self.fused: LinearFitModel | None = None

    def coefficients(self, landmark_displacement: np.ndarray) -> np.ndarray:
        d = np.asarray(landmark_displacement, np.float32)
        return d.reshape(len(d), -1) @ self.map

    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        return self._dense(landmark_displacement, None)

    def _dense(self, landmark_displacement: np.ndarray, base: np.ndarray | None,
               c: np.ndarray | None = None) -> np.ndarray:
        """The decoded displacements (``base`` None) or frames (``c``: the coefficients, if at hand). With a
        landmark fit, ``c D + W (x - (c D)[lm])`` is computed as ``c D' + W x`` (``D'``: the shapes with their
        own landmark residual spread, :meth:`~.landmark_fit.LandmarkFit.corrected_shapes`), with the base
        added, in one onnxruntime run per block of vertices (:attr:`fused`) on ``threads`` workers."""
        c = self.coefficients(landmark_displacement) if c is None else c
        if self.landmark_fit is None:
            return self.evaluate(c, base)
        if self.fused is None:  # numpy's BLAS (the benchmark's old-behaviour check)
            d = self.landmark_fit.apply(self._need_rig().evaluate(c), landmark_displacement)
            return d if base is None else self._checked(displace(base, d))
        offset = None if base is None else np.asarray(base, np.float32).reshape(-1)
        return self.fused(c, landmark_displacement, offset, None if base is None else self.source).reshape(len(c), -1, 3)

    def decode_frames(self, landmark_displacement: np.ndarray,
                      chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The dense frames and their ARKit weights; the weights need only the coefficients, so their solve
        runs on one of the ``threads`` while the others evaluate the shapes."""
        return self._beside(landmark_displacement, None)

    def decode_onto(self, base: np.ndarray, landmark_displacement: np.ndarray,
                    chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self._beside(landmark_displacement, base)  # the base is added by the product's workers

    def _beside(self, landmark_displacement: np.ndarray, base: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """The frames and the weights: the weights' solve is submitted first to the product's pool, whose
        worker then joins the vertex blocks; the caller's thread runs blocks from the start, and the solve
        itself if the worker has not begun it when the blocks are done."""
        product = self.fused or self.matmul
        if product is None:
            return self._dense(landmark_displacement, base), self.blendshapes(landmark_displacement, None)
        c = self.coefficients(landmark_displacement)

        def solve() -> np.ndarray:
            return self._weights_of(landmark_displacement, None, c)

        with product.model.placed():
            weights = product.model.submit(solve)
            frames = self._dense(landmark_displacement, base, c)
            return frames, product.model.claim(weights, solve)  # not started by then: solved here

    def blendshapes(self, landmark_displacement: np.ndarray, dense: np.ndarray | None) -> np.ndarray:
        return self._weights_of(landmark_displacement, dense, None)

    def _weights_of(self, landmark_displacement: np.ndarray, dense: np.ndarray | None,
                    c: np.ndarray | None) -> np.ndarray:
        if self.settings.get("blendshapes", "dense") == "landmarks":
            return self.weights_from_landmarks(landmark_displacement)
        if self.laplacian is not None and (self.settings.get("smooth") or {}).get("iterations"):
            return self.weights_from_dense(dense)
        # the dense output is c @ D + W r (r: the landmark residual), so A^T b = c (D D_free^T) + r (W^T D_free^T):
        # no pass over the vertices
        c = (self.coefficients(landmark_displacement) if c is None else c).astype(np.float64)
        rhs = c @ self.dense_gram()
        if self.landmark_fit is not None:
            r = np.asarray(landmark_displacement, np.float64).reshape(len(c), -1) - c @ self.landmark_deltas()
            rhs = rhs + r @ self.landmark_gram()
        return self.dense_solver().solve_normal(rhs)

    def landmark_deltas(self) -> np.ndarray:
        """(52, K * 3) float64: the shapes at the landmark vertices (cached)."""
        if self._landmark_deltas is None:
            self._landmark_deltas = self.rig.landmark_design().T.copy()
        return self._landmark_deltas

    def dense_gram(self) -> np.ndarray:
        """(52, free) ``D D_free^T``: the coefficients' part of ``A^T b`` (cached)."""
        if self._gram_full is None:
            self._gram_full = self._need_rig().dense_gram()[:, self.dense_solver().free]
        return self._gram_full

    def landmark_gram(self) -> np.ndarray:
        """(K * 3, free) ``sum_v W[v, k] D[s, v, xyz]``: the landmark residual's part of ``A^T b`` with a
        landmark fit (cached; one GEMM, an einsum took 0.3 s of the first run)."""
        if self._gram_fit is None:
            free, w = self.dense_solver().free, self.landmark_fit.weights
            g = np.zeros((w.shape[1], 3 * len(free)))
            for v in range(0, len(w), _GRAM_VERTICES):  # float64 temporaries of a block of vertices (~3 MB)
                d = self.rig.deltas[free, v:v + _GRAM_VERTICES].transpose(1, 0, 2).reshape(-1, 3 * len(free))
                g += w[v:v + _GRAM_VERTICES].T.astype(np.float64) @ d.astype(np.float64)
            self._gram_fit = g.reshape(-1, len(free), 3).transpose(0, 2, 1).reshape(-1, len(free))
        return self._gram_fit


class RigDecoder(Decoder):
    """ARKit weights solved from the landmarks drive the rig; :meth:`blendshapes` are those weights."""

    kind = "rig"

    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        return self.evaluate(self.weights_from_landmarks(landmark_displacement))

    def decode_frames(self, landmark_displacement: np.ndarray,
                      chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        w = self.weights_from_landmarks(landmark_displacement)
        return self.evaluate(w), w

    def decode_onto(self, base: np.ndarray, landmark_displacement: np.ndarray,
                    chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        w = self.weights_from_landmarks(landmark_displacement)
        return self.evaluate(w, base), w

    def blendshapes(self, landmark_displacement: np.ndarray, dense: np.ndarray) -> np.ndarray:
        return self.weights_from_landmarks(landmark_displacement)
