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
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

from .arkit_names import ARKIT_INDEX, ARKIT_NAMES
from .arkit_rig import ArkitRig
from .arkit_solve import BoundedLeastSquares
from .errors import InputError, ModelError
from .motion import displace
from .onnx_matmul import MatMulModel

DECODER_KINDS = ("s2d", "linear", "rig")
RIG_FILE = "rig.npz"
LINEAR_FILE = "linear.npz"
LINEAR_FORMAT = "landmark-to-arkit-coefficients-v1"
DECODE_CHUNK = 4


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

    def __init__(self, rig: ArkitRig | None, landmarks: np.ndarray, settings: dict | None = None):
        self.rig = rig
        self.landmarks = np.asarray(landmarks, np.int64)
        self.settings = dict(settings or {})
        self._landmark_solver: BoundedLeastSquares | None = None
        self._dense_solver: BoundedLeastSquares | None = None
        #: the rig evaluation ``weights @ shapes`` (:class:`~.onnx_matmul.MatMulModel`: ``threads``
        #: concurrent single-threaded runs); None: numpy (:meth:`ArkitRig.evaluate`)
        self.matmul: MatMulModel | None = None

    def evaluate(self, weights: np.ndarray, base: np.ndarray | None = None) -> np.ndarray:
        """Dense displacements (T, N, 3) float32 of ARKit weights / coefficients (T, 52) on the rig's shapes;
        with ``base`` (N, 3), the frames ``base + displacements`` (:func:`~.motion.displace`) instead."""
        rig = self._need_rig()
        if self.matmul is None:
            d = rig.evaluate(weights)
            return d if base is None else displace(base, d)
        offset = None if base is None else np.asarray(base, np.float32).reshape(-1)
        return self.matmul(weights, offset).reshape(-1, rig.num_vertices, 3)

    # ------------------------------------------------------------------------------------- solvers
    def landmark_solver(self) -> BoundedLeastSquares:
        """Bounded least squares from landmark displacements (204 rows) to the 52 weights."""
        if self._landmark_solver is None:
            self._landmark_solver = landmark_solver(self._need_rig(), self.settings)
        return self._landmark_solver

    def dense_solver(self) -> BoundedLeastSquares:
        if self._dense_solver is None:
            rig = self._need_rig()
            self._dense_solver = BoundedLeastSquares(rig.dense_design(), fixed_zero=~rig.present)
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
        rhs = flat @ self._need_rig().flat[solver.free].T
        return solver.solve_normal(rhs.astype(np.float64))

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
        on the neutral ``base`` (N, 3)."""
        dense, weights = self.decode_frames(landmark_displacement, chunk)
        return displace(base, dense), weights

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
                 chunk: int = DECODE_CHUNK):
        super().__init__(rig, landmarks, settings)
        self.model, self.chunk = model, max(1, int(chunk))

    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        d = np.asarray(landmark_displacement, np.float32)
        step = max(1, int(chunk or self.chunk))
        if not len(d):
            return np.zeros((0, self.rig.num_vertices if self.rig else 0, 3), np.float32)
        return self.model.run_chunks("landmark_displacement", d, step)  # up to ``threads`` runs at once


class LinearDecoder(Decoder):
    """Unbounded coefficients ``landmarks @ map`` on the face's 52 ARKit shapes."""

    kind = "linear"

    def __init__(self, rig: ArkitRig, coefficient_map: np.ndarray, landmarks: np.ndarray,
                 settings: dict | None = None):
        super().__init__(rig, landmarks, settings)
        self.map = np.asarray(coefficient_map, np.float32)
        if self.map.shape != (3 * len(self.landmarks), len(ARKIT_NAMES)):
            raise ModelError(f"{LINEAR_FILE}: map must be ({3 * len(self.landmarks)}, 52), got {self.map.shape}")
        self._gram_full: np.ndarray | None = None

    def coefficients(self, landmark_displacement: np.ndarray) -> np.ndarray:
        d = np.asarray(landmark_displacement, np.float32)
        return d.reshape(len(d), -1) @ self.map

    def decode(self, landmark_displacement: np.ndarray, chunk: int | None = None) -> np.ndarray:
        return self.evaluate(self.coefficients(landmark_displacement))

    def decode_frames(self, landmark_displacement: np.ndarray,
                      chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The dense frames and their ARKit weights; the weights need only the coefficients, so their solve
        runs on one of the ``threads`` while the others evaluate the shapes."""
        return self._beside(landmark_displacement, None)

    def decode_onto(self, base: np.ndarray, landmark_displacement: np.ndarray,
                    chunk: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self._beside(landmark_displacement, base)  # the base is added by the product's workers

    def _beside(self, landmark_displacement: np.ndarray, base: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        if self.matmul is None:
            return self.evaluate(self.coefficients(landmark_displacement), base), \
                self.blendshapes(landmark_displacement, None)
        weights = self.matmul.model.submit(lambda: self.blendshapes(landmark_displacement, None))
        return self.evaluate(self.coefficients(landmark_displacement), base), weights.result()

    def blendshapes(self, landmark_displacement: np.ndarray, dense: np.ndarray | None) -> np.ndarray:
        if self.settings.get("blendshapes", "dense") == "landmarks":
            return self.weights_from_landmarks(landmark_displacement)
        # the dense output is c @ D, so A^T b = c (D D_free^T): no pass over the vertices
        solver = self.dense_solver()
        if self._gram_full is None:
            flat = self.rig.flat.astype(np.float64)
            self._gram_full = flat @ flat[solver.free].T
        return solver.solve_normal(self.coefficients(landmark_displacement).astype(np.float64) @ self._gram_full)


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


def load_linear_map(path, data: bytes | None = None) -> np.ndarray:
    """The (204, 52) map of ``linear.npz`` (``data``: its bytes, already read and checked)."""
    try:
        with np.load(path if data is None else io.BytesIO(data), allow_pickle=False) as z:
            if str(z["format"]) != LINEAR_FORMAT:
                raise ModelError(f"{path.name} is in format {z['format']}, this runtime reads {LINEAR_FORMAT}")
            return np.asarray(z["map"], np.float32)
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise ModelError(f"{path} is not a facemotion linear decoder ({exc}); rebuild the models") from None


def check_kind(kind: str, available) -> str:
    """``kind`` if the bundle has it, else an :class:`InputError` naming the kinds it has."""
    if kind not in DECODER_KINDS:
        raise InputError(f"unknown decoder kind '{kind}'; use one of {', '.join(DECODER_KINDS)}")
    if kind not in available:
        raise InputError(f"this model bundle has no '{kind}' decoder; it has {', '.join(sorted(available))}")
    return kind


def open_decoder(bundle, kind: str | None = None, chunk: int = DECODE_CHUNK) -> Decoder:
    """The ``kind`` decoder of a :class:`~.models.ModelBundle` (default: the bundle's default kind)."""
    kind = check_kind(kind or bundle.default_decoder, bundle.decoder_kinds)
    settings = bundle.decoders["kinds"][kind]
    rig = bundle.arkit_rig()
    landmarks = bundle.decoder_contract.landmarks
    if kind == "s2d":
        return S2dDecoder(bundle.decoder, rig, landmarks, settings, chunk)
    if rig is None:
        raise ModelError(f"the '{kind}' decoder needs {RIG_FILE}, which the manifest does not list; rebuild the models")
    if kind == "linear":
        decoder = LinearDecoder(rig, bundle.read_model_file(settings.get("file", LINEAR_FILE), load_linear_map),
                                landmarks, settings)
    else:
        decoder = RigDecoder(rig, landmarks, settings)
    # the shapes' product on onnxruntime, ``threads`` runs at once (numpy's BLAS pool ignores ``threads``)
    decoder.matmul = MatMulModel(rig.flat, workers=bundle.threads, providers=bundle.decoder.providers)
    return decoder
