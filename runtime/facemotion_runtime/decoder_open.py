"""Opening a bundle's decoder: :func:`open_decoder` builds the kind the manifest's ``decoders`` section names
(:mod:`.decoders`) with its files, its refinements and its products on onnxruntime (``threads`` workers)."""

from __future__ import annotations

import io
import zipfile

import numpy as np

from .decoders import (
    DECODE_CHUNK,
    DECODER_KINDS,
    LINEAR_FILE,
    LINEAR_FORMAT,
    RIG_FILE,
    Decoder,
    LinearDecoder,
    RigDecoder,
    S2dDecoder,
)
from .errors import InputError, ModelError
from .landmark_fit import LandmarkFit, load_landmark_fit
from .linear_fit_model import LinearFitModel
from .onnx_matmul import MatMulModel
from .surface_smooth import MeshLaplacian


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


def bundle_landmark_fit(bundle, settings: dict) -> LandmarkFit | None:
    """The :class:`LandmarkFit` a kind's manifest entry names (``"landmark_fit"``), or None."""
    name = settings.get("landmark_fit")
    if not name:
        return None
    dc = bundle.decoder_contract
    return bundle.read_model_file(str(name), lambda path, data: load_landmark_fit(
        path, data, landmarks=dc.landmarks, num_vertices=dc.num_vertices))


def open_decoder(bundle, kind: str | None = None, chunk: int = DECODE_CHUNK, refine: bool = True) -> Decoder:
    """The ``kind`` decoder of a :class:`~.models.ModelBundle` (default: the bundle's default kind);
    ``refine`` False leaves out the smoothing and the landmark fit (the decoder as it was trained)."""
    kind = check_kind(kind or bundle.default_decoder, bundle.decoder_kinds)
    settings = bundle.decoders["kinds"][kind]
    rig = bundle.arkit_rig()
    landmarks = bundle.decoder_contract.landmarks
    fit = bundle_landmark_fit(bundle, settings) if refine and kind != "rig" else None
    if kind == "s2d":
        smooth = refine and int((settings.get("smooth") or {}).get("iterations", 0)) > 0
        lap = MeshLaplacian(bundle.face.faces, bundle.decoder_contract.num_vertices) if smooth else None
        decoder = S2dDecoder(bundle.decoder, rig, landmarks, settings, chunk, fit, lap)
        decoder.threads, decoder.providers = bundle.threads, bundle.decoder.providers
        if fit is not None:  # the residual's spread on onnxruntime too (``threads`` runs of vertex blocks)
            fit.product = MatMulModel(fit.weights.T, workers=bundle.threads, providers=bundle.decoder.providers,
                                      name="landmark_spread.onnx")
        return decoder
    if rig is None:
        raise ModelError(f"the '{kind}' decoder needs {RIG_FILE}, which the manifest does not list; rebuild the models")
    if kind == "linear":
        decoder = LinearDecoder(rig, bundle.read_model_file(settings.get("file", LINEAR_FILE), load_linear_map),
                                landmarks, settings, fit)
    else:
        decoder = RigDecoder(rig, landmarks, settings)
    # the shapes' product on onnxruntime, ``threads`` runs at once (numpy's BLAS pool ignores ``threads``)
    providers = bundle.decoder.providers
    decoder.threads, decoder.providers = bundle.threads, providers
    if fit is None:
        decoder.matmul = MatMulModel(rig.flat, workers=bundle.threads, providers=providers)
    else:  # the linear kind with its landmark fit: c D' + W x + base (LinearDecoder._dense)
        decoder.fused = LinearFitModel(fit.corrected_shapes(rig.flat), fit.weights, workers=bundle.threads,
                                       providers=providers)
    return decoder
