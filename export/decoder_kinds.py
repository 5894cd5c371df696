"""The ``linear`` and ``rig`` decoder kinds of a bundle: the face's ARKit shapes, the fitted maps, the files.

* :func:`face_arkit_rig`: the rig's shapes mapped to Apple's 52 (:mod:`facemotion_runtime.arkit_rig`) and
  carried onto the bundle's face by deformation transfer when the face is not the rig's own neutral;
* :func:`fit_linear_map`: the ``linear`` kind's (204, 52) map, least squares from the training frames'
  landmark displacements to their coefficients on the ARKit shapes, ridge picked on held-back takes;
* :func:`choose_rig_settings`: the ``rig`` kind's landmark solver (ridge; shapes pinned to 0), picked on
  the same held-back frames by dense error;
* :func:`write_kinds`: ``rig.npz`` + ``linear.npz`` into a bundle folder.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.arkit_names import ARKIT_NAMES
from facemotion_runtime.arkit_rig import MAX_STORAGE_ERROR_MM, ArkitRig
from facemotion_runtime.decoders import LINEAR_FILE, LINEAR_FORMAT, RIG_FILE, RigDecoder

GAZE = tuple(n for n in ARKIT_NAMES if n.startswith("eyeLook"))
RIDGE_GRID = (0.0, 1e-4, 1e-3, 1e-2, 3e-2, 1e-1)  # relative to the mean diagonal of the normal equations
LINEAR_RIDGE_GRID = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1)


def mean_vertex_error(pred: np.ndarray, truth: np.ndarray) -> float:
    """Mean per-vertex Euclidean distance (mm) of (F, N, 3) arrays."""
    d = np.asarray(pred, np.float32).reshape(len(truth), -1, 3) - np.asarray(truth, np.float32).reshape(len(truth), -1, 3)
    return float(np.sqrt((d * d).sum(-1)).mean())


def face_arkit_rig(rig, face_neutral: np.ndarray, source: str) -> ArkitRig:
    """The bundle face's 52 ARKit shapes from a training rig (deformation transfer onto ``face_neutral``)."""
    deltas = np.asarray(rig.shape_deltas, np.float64)
    face_neutral = np.asarray(face_neutral, np.float64)
    if np.abs(face_neutral - rig.neutral).max() > 1e-6:
        from training.data.synth.transfer import DeformationTransfer

        dt = DeformationTransfer(rig.neutral, rig.faces)
        deltas = DeformationTransfer.apply(dt.matrices(face_neutral), deltas)
    out = ArkitRig.from_named(list(rig.shape_names), deltas, rig.landmarks, source)
    err = out.storage_error_mm()
    if err > MAX_STORAGE_ERROR_MM:
        raise ValueError(f"compact rig storage error {err:.4f} mm exceeds {MAX_STORAGE_ERROR_MM} mm")
    return ArkitRig.decode(out.encode())  # the stored form, exactly as the runtime will read it


def split_frames(n: int, fraction: float = 0.15, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    order = np.random.default_rng(seed).permutation(n)
    k = max(1, int(round(fraction * n)))
    return np.sort(order[k:]), np.sort(order[:k])


def coefficients_on_rig(arkit: ArkitRig, dense: np.ndarray) -> np.ndarray:
    """Least-squares coefficients (F, 52) of dense displacements on the ARKit shapes (absent shapes 0)."""
    p = np.nonzero(arkit.present)[0]
    basis = arkit.flat[p].astype(np.float64)  # (P, 3N)
    gram = basis @ basis.T
    rhs = (np.asarray(dense, np.float32).reshape(len(dense), -1) @ arkit.flat[p].T).astype(np.float64)
    out = np.zeros((len(dense), len(ARKIT_NAMES)))
    out[:, p] = np.linalg.solve(gram, rhs.T).T
    return out


def _ridge_map(lm: np.ndarray, coef: np.ndarray, ridge: float) -> np.ndarray:
    x = np.asarray(lm, np.float64).reshape(len(lm), -1)
    xtx = x.T @ x
    lam = ridge * float(np.trace(xtx)) / len(xtx)
    return np.linalg.solve(xtx + lam * np.eye(len(xtx)), x.T @ coef)


def fit_linear_map(arkit: ArkitRig, lm: np.ndarray, dense: np.ndarray, val: np.ndarray,
                   seed: int = 0) -> tuple[np.ndarray, dict]:
    """The ``linear`` map (204, 52) and its fit report; ridge picked on the frames ``val`` (indices)."""
    coef = coefficients_on_rig(arkit, dense)
    fit = np.setdiff1d(np.arange(len(lm)), val)
    errors = {}
    for r in LINEAR_RIDGE_GRID:
        m = _ridge_map(lm[fit], coef[fit], r)
        pred = arkit.evaluate((lm[val].reshape(len(val), -1) @ m).astype(np.float32))
        errors[r] = mean_vertex_error(pred, dense[val])
    best = min(errors, key=errors.get)
    return _ridge_map(lm, coef, best).astype(np.float32), {"ridge": best, "val_mm": errors}


def choose_rig_settings(arkit: ArkitRig, lm: np.ndarray, dense: np.ndarray, val: np.ndarray) -> dict:
    """The ``rig`` kind's landmark solver settings with the lowest dense error on the frames ``val``."""
    design = arkit.landmark_design()
    scale = float(np.mean(np.sum(design * design, axis=0)))
    results = {}
    for unseen in ((), GAZE):
        for r in RIDGE_GRID:
            settings = {"ridge": r * scale, "unseen": ["tongueOut", *unseen]}
            pred = RigDecoder(arkit, arkit.landmarks, settings).decode(lm[val])
            results[(unseen == GAZE, r)] = (mean_vertex_error(pred, dense[val]), settings)
    (gaze_pinned, r), (err, best) = min(results.items(), key=lambda kv: kv[1][0])
    report = {f"{'gaze_pinned' if g else 'gaze_free'}_ridge{rr:g}": e for (g, rr), (e, _) in results.items()}
    return {**best, "relative_ridge": r, "gaze_pinned": gaze_pinned, "val_mm": err, "search_mm": report}


def write_kinds(out: Path, arkit: ArkitRig, linear_map: np.ndarray, source: str) -> list[str]:
    """Write ``rig.npz`` and ``linear.npz`` into ``out``; returns the file names."""
    arkit.save(out / RIG_FILE)
    with atomic_path(out / LINEAR_FILE) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, format=np.asarray(LINEAR_FORMAT), map=np.asarray(linear_map, np.float32),
                                names=np.asarray(ARKIT_NAMES), source=np.asarray(source))
    for name in (RIG_FILE, LINEAR_FILE):
        (out / name).chmod(0o644)
    return [RIG_FILE, LINEAR_FILE]
