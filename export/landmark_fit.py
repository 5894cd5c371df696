"""Build step: the landmark-exact correction ``landmark_fit.npz`` and the S2D smoothing setting (scipy here;
the runtime only multiplies, :mod:`facemotion_runtime.landmark_fit`).

A decoder's landmark vertices miss the landmark displacements it was given (residual ``r`` (68, 3)).
:func:`correction_weights` (:mod:`training.s2d.landmark_correction`) makes the fixed matrix ``W`` (N, 68) that spreads ``r`` over the face, so
``corrected = decoded + W r`` hits every landmark exactly (``W``'s landmark rows are the identity).
Column k of ``W`` is the screened harmonic function of the face's uniform graph Laplacian ``L`` that is
1 at landmark k and 0 at the other landmarks:

    (L + (h / length)^2 I) c = 0 off the landmarks,    c[landmarks] = e_k,

``h`` the mean edge length (mm). By the maximum principle every weight lies in [0, 1] (a biharmonic
interpolant overshoots to 1.5 beside the mouth corners of the ICT face and raises the error there), the
weights fade out over about ``length`` mm, and the correction is as smooth as the mesh allows off the
landmarks. :func:`choose_settings` picks ``length`` by the dense error of the ``s2d`` and ``linear``
decoders after the correction on validation frames, then the number of smoothing steps of S2D-Dec
(:class:`facemotion_runtime.surface_smooth.MeshLaplacian`): among the settings whose roughness is at most
:data:`ROUGHNESS_LIMIT` times the truth's, the fewest steps within :data:`TOLERANCE` of the lowest error.
(The training frames carry the synthesiser's 0.05 mm vertex noise, which makes their truth rough: there
the limit rarely binds and the error decides; ``benchmarks.decoder_quality`` measures the roughness
against clean held-out truth.) :func:`write_landmark_fit` stores ``W`` as float16 (the
landmark rows, 0 and 1, stay exact; ~1e-3 relative rounding elsewhere) with entries under :data:`DROP`
zeroed (they compress away).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.landmark_fit import LANDMARK_FIT_FILE, LANDMARK_FIT_FORMAT, LandmarkFit
from facemotion_runtime.surface_smooth import MeshLaplacian

from training.s2d.landmark_correction import DROP, correction_weights, mean_edge_mm, stored, uniform_laplacian  # noqa: F401

LENGTHS_MM = (8.0, 16.0, 32.0, 64.0)
SMOOTH_STEPS = ((0, 1.0), (1, 0.5), (1, 1.0), (2, 0.5), (2, 1.0), (3, 1.0), (4, 1.0))
ROUGHNESS_LIMIT = 1.2
TOLERANCE = 0.02  # the fewest smoothing steps within 2 % of the best error (each step costs a pass)
CHUNK = 64


def _errors(pred: np.ndarray, truth: np.ndarray) -> float:
    return float(np.linalg.norm(pred - truth, axis=-1).mean())


def choose_settings(vertices: np.ndarray, faces: np.ndarray, landmarks: np.ndarray,
                    raw: dict[str, np.ndarray], truth: np.ndarray) -> tuple[np.ndarray, dict]:
    """(stored ``W``, settings) chosen on validation frames: ``raw`` {kind: decoded (F, N, 3)} of the
    ``s2d`` and ``linear`` decoders before any refinement, ``truth`` (F, N, 3).

    settings: ``length_mm``, ``smooth`` ({"iterations", "step"} for s2d), and the search's errors."""
    lm = np.asarray(landmarks, np.int64)
    target = truth[:, lm]
    search: dict = {"length_mm": {}, "smooth": {}}
    best = None
    for length in LENGTHS_MM:
        fit = LandmarkFit(stored(correction_weights(vertices, faces, lm, length)), lm)
        errs = {k: _errors(fit.apply(d, target), truth) for k, d in raw.items()}
        search["length_mm"][f"{length:g}"] = {k: round(v, 5) for k, v in errs.items()}
        if best is None or sum(errs.values()) < best[0]:
            best = (sum(errs.values()), length, fit)
    _, length, fit = best
    lap = MeshLaplacian(faces, len(vertices))
    moving = np.linalg.norm(truth, axis=-1) > 0.1
    true_rough = float(lap.roughness(truth, moving).mean())
    chosen = []
    for it, step in SMOOTH_STEPS:
        out = fit.apply(lap.smooth(raw["s2d"], it, step), target)
        err, ratio = _errors(out, truth), float(lap.roughness(out, moving).mean()) / true_rough
        search["smooth"][f"{it}x{step:g}"] = {"s2d_mm": round(err, 5), "roughness_ratio": round(ratio, 3)}
        if ratio <= ROUGHNESS_LIMIT:
            chosen.append((err, it, step))
    if not chosen:  # nothing smooth enough: the smoothest
        it, step = SMOOTH_STEPS[-1]
    else:
        best_err = min(c[0] for c in chosen)
        _, it, step = next(c for c in chosen if c[0] <= best_err * (1 + TOLERANCE))
    settings = {"length_mm": length, "smooth": {"iterations": int(it), "step": float(step)},
                "roughness_limit": ROUGHNESS_LIMIT, "search": search, "validation_frames": int(len(truth))}
    return fit.weights.astype(np.float16), settings


def write_landmark_fit(out: Path, weights: np.ndarray, landmarks: np.ndarray, settings: dict) -> str:
    """Write ``out/landmark_fit.npz``; returns its name."""
    with atomic_path(Path(out) / LANDMARK_FIT_FILE) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, format=np.asarray(LANDMARK_FIT_FORMAT), weights=stored(weights),
                                landmarks=np.asarray(landmarks, np.int64),
                                length_mm=np.asarray(float(settings["length_mm"])))
    (Path(out) / LANDMARK_FIT_FILE).chmod(0o644)
    return LANDMARK_FIT_FILE
