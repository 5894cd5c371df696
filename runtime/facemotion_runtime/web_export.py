"""The models of a bundle in the form the web page reads: ``web.json`` (layout and metadata) + ``web.bin``.

The page (sources in the repository's ``web/``, assembled by :mod:`.web_site`) runs the bundle's
``generator.onnx`` with onnxruntime-web and the decoder as plain matrix products, so this module writes
the decoder and everything around the generator as little-endian typed arrays in one ``web.bin``;
``web.json`` names each array's dtype, shape and byte offset (``arrays``) and carries the metadata:

* ``labels``, ``latent_dim``, ``frames``, ``prototypes`` (L, 68, 3): the generator's contract
  (:mod:`.compose` conventions); ``landmarks`` (68,) vertex indices, ``neutral`` (N, 3) float32 mm and
  ``faces`` (F, 3) of the face;
* the decoder, kind ``linear`` (coefficients = landmark displacement (204,) @ ``linear_map`` (204, 52),
  dense = coefficients @ ``shapes`` (52, N*3)) or ``rig`` (dense = ARKit weights @ ``shapes``);
* the ARKit weights: ``weights_from`` says what the page multiplies by ``weights_rhs`` to get the right-hand
  side ``A^T b`` of :class:`~.arkit_solve.BoundedLeastSquares` (``"coefficients"``: the linear
  coefficients (52,), ``"landmarks"``: the landmark displacement (204,)); ``weights_gram`` is its ``G`` over
  the ``weights_free`` unknowns, the box ``[weights_lo, weights_hi]`` (the same normal equations
  :mod:`.decoders` solves);
* with a landmark fit (the ``linear`` kind, :mod:`.landmark_fit`): ``shapes`` are the corrected shapes ``D'``,
  ``spread`` (68, N) the fit's weights transposed and ``weights_rhs_landmarks`` (204, free) the landmark
  displacement's part of ``A^T b``, so dense = ``c D' + W x`` exactly as :class:`~.decoders.LinearDecoder`;
  ``arkit_shapes`` (52, N*3) the rig's own shapes, which the page's GLB download animates with the ARKit weights;
* ``decode.onnx`` (:mod:`.web_graph`): ``coefficients @ shapes + neutral``, the dense frames as onnxruntime-web
  runs them (the page can also do the same product in JavaScript, ``decode: "js"``);
* ``noise`` (seeds, transitions, latent) float32: numpy's :func:`~.compose.noise` of seeds
  ``0 .. noise_seeds - 1``, so a seed in that range gives the page the same latent vectors as Python
  (the noise of ``k`` transitions is the first ``k`` rows of the longest draw);
* ``arkit_names``, ``llf_columns``, ``llf_to_arkit``: the weight file layouts of :mod:`.arkit_files`.

An ``s2d`` bundle default is not exported (the page would need the ONNX decoder); pass ``decoder="linear"``
or ``"rig"``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .arkit_files import LLF_COLUMNS, LLF_TO_ARKIT
from .arkit_names import ARKIT_NAMES
from .compose import noise
from .decoders import LinearDecoder, RigDecoder
from .errors import InputError, ModelError
from .models import GENERATOR_FILE
from .web_graph import decode_graph_bytes

WEB_FORMAT = "facemotion-web-v1"
DECODE_GRAPH = "decode.onnx"
WEB_KINDS = ("linear", "rig")
NOISE_SEEDS = 64
NOISE_TRANSITIONS = 16


def _weights_system(decoder) -> tuple[str, np.ndarray, object]:
    """(what the page multiplies, the matrix giving ``A^T b`` of the free unknowns, the solver)."""
    if decoder.kind == "rig" or decoder.settings.get("blendshapes", "dense") == "landmarks":
        solver = decoder.landmark_solver()
        return "landmarks", solver.design, solver
    rhs = decoder.dense_gram()  # the dense output is c @ D (decoders.py)
    if decoder.landmark_fit is not None:  # c D + W (x - c D[lm]): A^T b = c (G - D_lm G_fit) + x G_fit
        d_lm = decoder.rig.deltas[:, decoder.landmarks].reshape(len(decoder.rig.deltas), -1).astype(np.float64)
        rhs = rhs - d_lm @ decoder.landmark_gram()
    return "coefficients", rhs, decoder.dense_solver()


def web_arrays(fm, noise_seeds: int = NOISE_SEEDS, noise_transitions: int = NOISE_TRANSITIONS) -> tuple[dict, dict]:
    """(metadata, arrays by name) of a :class:`~.api.FaceMotion` for the page."""
    dec = fm.decoder
    if not isinstance(dec, (LinearDecoder, RigDecoder)):
        raise InputError(f"the page runs the {' and '.join(WEB_KINDS)} decoders; this one is '{dec.kind}': "
                         "pick one with --decoder linear (or rig)")
    gc = fm.bundle.generator_contract
    frames = int(fm.bundle.manifest["files"][GENERATOR_FILE].get("metadata", {}).get("frames", 30))
    weights_from, rhs, solver = _weights_system(dec)
    fit = getattr(dec, "landmark_fit", None)  # the linear kind's landmark fit: dense = c D' + W x
    arrays = {
        "prototypes": np.asarray(gc.prototypes, np.float64),
        "landmarks": np.asarray(fm.landmark_indices, np.int32),
        "neutral": np.asarray(fm.face.vertices, np.float32),
        "faces": np.asarray(fm.face.faces, np.uint32),
        "shapes": np.asarray(dec.rig.flat if fit is None else fit.corrected_shapes(dec.rig.flat), np.float32),
        "weights_rhs": np.asarray(rhs, np.float64),
        "weights_gram": np.asarray(solver.gram, np.float64),
        "weights_free": np.asarray(solver.free, np.int32),
        "noise": np.stack([noise(s, noise_transitions, latent_dim=gc.latent_dim) for s in range(max(1, noise_seeds))]),
        "llf_to_arkit": np.asarray(LLF_TO_ARKIT, np.int32),
    }
    if dec.kind == "linear":
        arrays["linear_map"] = np.asarray(dec.map, np.float32)
    if fit is not None:
        arrays["spread"] = np.ascontiguousarray(fit.weights.T, np.float32)  # (K, N)
        arrays["arkit_shapes"] = np.asarray(dec.rig.flat, np.float32)  # the page's GLB: ARKit shapes + weights
        arrays["weights_rhs_landmarks"] = dec.landmark_gram()  # (K * 3, free)
    meta = {"format": WEB_FORMAT, "decoder": dec.kind, "labels": list(gc.labels), "latent_dim": int(gc.latent_dim),
            "frames": frames, "weights_from": weights_from, "weights_lo": solver.lo, "weights_hi": solver.hi,
            "noise_seeds": int(noise_seeds), "noise_transitions": int(noise_transitions),
            "arkit_names": list(ARKIT_NAMES), "llf_columns": list(LLF_COLUMNS), "generator": GENERATOR_FILE,
            "decode_graph": DECODE_GRAPH, "landmark_fit": fit is not None,
            "num_vertices": int(len(fm.face.vertices))}
    return meta, arrays


def _pack(arrays: dict) -> tuple[dict, bytes]:
    """Arrays laid out back to back (8-byte aligned), with their layout."""
    layout, parts, offset = {}, [], 0
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        data = a.astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
        layout[name] = {"dtype": a.dtype.name, "shape": list(a.shape), "offset": offset}
        pad = (-len(data)) % 8
        parts += [data, b"\0" * pad]
        offset += len(data) + pad
    return layout, b"".join(parts)


def export_web_models(out_dir: str | os.PathLike, models_dir: str | os.PathLike | None = None, *,
                      decoder: str | None = None) -> Path:
    """Write ``web.json``, ``web.bin``, ``generator.onnx`` and ``decode.onnx`` (:mod:`.web_graph`) of a bundle
    into ``out_dir``; returns it."""
    from .api import FaceMotion

    fm = FaceMotion.load(models_dir, threads=1, decoder=decoder)
    if fm.bundle.arkit_rig() is None:
        raise ModelError("the page needs the bundle's ARKit rig (rig.npz); rebuild the models")
    meta, arrays = web_arrays(fm)
    layout, blob = _pack(arrays)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    graph = decode_graph_bytes(*arrays["shapes"].shape, len(arrays["landmarks"]) if "spread" in arrays else None)
    for name, data in (("web.bin", blob), (GENERATOR_FILE, (fm.bundle.directory / GENERATOR_FILE).read_bytes()),
                       (DECODE_GRAPH, graph),
                       ("web.json", json.dumps({**meta, "arrays": layout}, indent=1).encode())):
        with atomic_path(out / name) as tmp:
            Path(tmp).write_bytes(data)
    return out
