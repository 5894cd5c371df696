"""Step of the default-model build: make the ``linear`` and ``rig`` kinds, score all three, pick the default.

:func:`build_kinds` (called by :mod:`export.build_default_models` after S2D-Dec is exported):

1. the bundle face's 52 ARKit shapes from the training rig (``rig.npz``, :func:`.decoder_kinds.face_arkit_rig`);
2. on every 4th frame of the training takes: the ``linear`` map and the ``rig`` solver settings, each
   tuned on 15 % of the takes held back (``linear.npz``); PCA-220 on every 8th;
3. held-out frames of new synthetic subjects (seed :data:`~training.data.synth.heldout.HELDOUT_SEED`, so
   none of the shipped models saw them) with their true weights: every kind scored
   (:func:`.score_kinds.score_kinds`) beside PCA-220 fitted on the training frames;
4. the landmark fit (``landmark_fit.npz``, :mod:`.landmark_fit`) and S2D-Dec's smoothing steps, chosen
   on the held-back training frames, refine the ``s2d`` and ``linear`` kinds before they are scored;
5. the kind with the lowest dense error becomes the bundle's default, each kind's ARKit weights come from
   the source (dense output or landmarks) with the lowest weight error; all numbers go into the
   manifest's ``decoders`` section (see :mod:`facemotion_runtime.decoders`).
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np
from facemotion_runtime.decoders import LINEAR_FILE, RIG_FILE, LinearDecoder, RigDecoder, S2dDecoder
from facemotion_runtime.landmark_fit import LANDMARK_FIT_FILE, LandmarkFit
from facemotion_runtime.mesh_io import read_mesh
from facemotion_runtime.models import DECODER_FILE, FACE_FILE
from facemotion_runtime.session import OnnxModel
from facemotion_runtime.surface_smooth import MeshLaplacian

from .decoder_kinds import choose_rig_settings, face_arkit_rig, fit_linear_map, split_frames, write_kinds
from .landmark_fit import choose_settings, write_landmark_fit
from .score_kinds import choose, score_kinds

TRAIN_FRAME_STEP = 4
PCA_FRAME_STEP = 8  # PCA-220's exact eigendecomposition is O(frames^3): every 8th frame (~2,900 on ICT)
HELDOUT_SUBJECTS = 4
HELDOUT_FRAME_STEP = 6
REFINE_VAL_FRAMES = 300  # validation frames (evenly spaced) that choose the landmark fit and the smoothing


def thin_data(data, step: int):
    """``data`` with every ``step``-th frame of each take (a view on the same arrays)."""
    from training.data.dataset import FaceData, Take

    takes = [Take(t.subject, t.label, np.asarray(t.vertices[::step]), apex=None, kind=t.kind, end_label=t.end_label)
             for t in data.takes]
    return FaceData(data.faces, data.landmarks, data.neutrals, takes, data.units, data.source)


def training_frames(data, step: int = TRAIN_FRAME_STEP):
    """(landmark (F, 68, 3), dense (F, N, 3), take index (F,)) of every ``step``-th frame of each take."""
    takes = thin_data(data, step).takes
    dense = np.concatenate([t.vertices.astype(np.float32) - data.neutrals[t.subject][None] for t in takes])
    take_of = np.concatenate([np.full(len(t.vertices), i) for i, t in enumerate(takes)])
    lm = np.asarray(data.landmarks, np.int64)
    return dense[:, lm].copy(), dense, take_of


def build_kinds(out: Path, rig, data, preset, source: str, threads: int = 1, seed: int = 0,
                pca_k: int = 220, heldout_subjects: int = HELDOUT_SUBJECTS,
                heldout_step: int = HELDOUT_FRAME_STEP) -> tuple[dict, list[str]]:
    """Write ``rig.npz`` and ``linear.npz`` into ``out``; return the manifest's ``decoders`` section and
    the files written."""
    from training.data.synth.heldout import heldout_frames
    from training.s2d.baselines import PCA3DMM

    t0 = time.time()
    face = read_mesh(out / FACE_FILE)
    arkit = face_arkit_rig(rig, face.vertices, source)
    lm, dense, take_of = training_frames(data)
    _, val_takes = split_frames(len(data.takes), 0.15, seed)
    val = np.nonzero(np.isin(take_of, val_takes))[0]
    linear_map, linear_fit = fit_linear_map(arkit, lm, dense, val, seed)
    rig_settings = choose_rig_settings(arkit, lm, dense, val)
    print(f"  kinds: linear ridge {linear_fit['ridge']:g} (val {linear_fit['val_mm'][linear_fit['ridge']]:.3f} mm), "
          f"rig {rig_settings['relative_ridge']:g} gaze pinned {rig_settings['gaze_pinned']} "
          f"(val {rig_settings['val_mm']:.3f} mm)", file=sys.stderr)
    pca = PCA3DMM(k=pca_k, seed=seed).fit(thin_data(data, PCA_FRAME_STEP))
    solver = {k: rig_settings[k] for k in ("ridge", "unseen")}
    s2d_model = OnnxModel(out / DECODER_FILE, threads=threads)
    pick = val[np.linspace(0, len(val) - 1, min(REFINE_VAL_FRAMES, len(val))).astype(int)]
    raw = {"s2d": S2dDecoder(s2d_model, arkit, arkit.landmarks, solver).decode(lm[pick]),
           "linear": LinearDecoder(arkit, linear_map, arkit.landmarks, solver).decode(lm[pick])}
    fit_weights, refine = choose_settings(face.vertices, face.faces, arkit.landmarks, raw, dense[pick])
    del dense, raw
    fit = LandmarkFit(fit_weights, arkit.landmarks)
    lap = MeshLaplacian(face.faces, len(face.vertices))
    print(f"  kinds: landmark fit length {refine['length_mm']:g} mm, S2D smoothing {refine['smooth']}", file=sys.stderr)
    held = heldout_frames(rig, preset.labels, preset.recipes, subjects=heldout_subjects, seed=seed + 1000,
                          frame_step=heldout_step)
    smooth = {**solver, "smooth": refine["smooth"]}
    decoders = {
        "s2d": S2dDecoder(s2d_model, arkit, arkit.landmarks, smooth, landmark_fit=fit, laplacian=lap),
        "linear": LinearDecoder(arkit, linear_map, arkit.landmarks, solver, landmark_fit=fit),
        "rig": RigDecoder(arkit, arkit.landmarks, solver),
    }
    scores = score_kinds(decoders, held, arkit, {f"pca{pca_k}": lambda x: pca.predict(x)})
    default, sources = choose(scores, list(decoders))
    files = write_kinds(out, arkit, linear_map, source) + [write_landmark_fit(out, fit_weights, arkit.landmarks, refine)]
    kinds = {
        "s2d": {"file": DECODER_FILE, "blendshapes": sources["s2d"], "smooth": refine["smooth"],
                "landmark_fit": LANDMARK_FIT_FILE, **solver},
        "linear": {"file": LINEAR_FILE, "blendshapes": sources["linear"], "fit_ridge": linear_fit["ridge"],
                   "landmark_fit": LANDMARK_FIT_FILE, **solver},
        "rig": {"file": RIG_FILE, "blendshapes": "landmarks", **solver},
    }
    scores["fit"] = {"linear": {"ridge": linear_fit["ridge"], "val_mm": {f"{k:g}": v for k, v in linear_fit["val_mm"].items()}},
                     "rig": {k: v for k, v in rig_settings.items() if k not in ("ridge", "unseen")},
                     "train_frames": int(len(lm)), "train_frame_step": TRAIN_FRAME_STEP, "val_frames": int(len(val)),
                     "pca_components": int(pca.n_components_), "pca_frame_step": PCA_FRAME_STEP,
                     "refine": refine}
    scores["seconds"] = round(time.time() - t0, 1)
    return {"default": default, "kinds": kinds, "scores": scores,
            "chosen_by": "lowest mean per-vertex error (dense_mm) on the held-out frames"}, files


def cached_build_kinds(out: Path, cache: Path, key: dict | None, **kwargs) -> tuple[dict, list[str]]:
    """:func:`build_kinds`, re-used from ``cache`` when it was built for the same ``key`` (checkpoint and face
    sha256, rig, preset, seed, options); ``key`` None always rebuilds (and refreshes the cache)."""
    stamp = json.dumps(key, sort_keys=True) if key is not None else None
    names = (RIG_FILE, LINEAR_FILE, LANDMARK_FIT_FILE)
    if stamp is not None and (cache / "key.json").is_file() and (cache / "key.json").read_text() == stamp \
            and all((cache / n).is_file() for n in names):
        for n in names:
            shutil.copyfile(cache / n, out / n)
            (out / n).chmod(0o644)
        print(f"  kinds: re-used from {cache}", file=sys.stderr)
        return json.loads((cache / "spec.json").read_text()), list(names)
    spec, files = build_kinds(out, **kwargs)
    cache.mkdir(parents=True, exist_ok=True)
    (cache / "key.json").unlink(missing_ok=True)
    for n in files:
        shutil.copyfile(out / n, cache / n)
    (cache / "spec.json").write_text(json.dumps(spec, indent=1))
    if stamp is not None:
        (cache / "key.json").write_text(stamp)
    return spec, files
