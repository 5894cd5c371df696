"""ARKit weights and the decoder kinds on held-out synthesised subjects: ``docs/results/arkit.json``, ``docs/arkit.md``.

    python -m benchmarks.arkit [--models models] [--rig ict] [--preset coma-emotions] [--subjects 6]
        [--frame-step 6] [--seed 1000] [--threads 1]

New subjects of the rig (a seed no shipped model saw: ``--seed``) perform every label of the preset; their
true rig weights are known (:func:`training.data.synth.heldout.heldout_frames`, clean truth). On these
frames, through the runtime's own decoders of the bundle (``facemotion_runtime.decoders``):

* ``weight_mae``: mean |w - w_true| over the 52 ARKit weights of the bundle's default kind, solved the way
  the bundle solves them (``decoders.kinds.<default>.blendshapes``);
* ``rig_from_weights_mm``: mean per-vertex error of the face's rig driven by those weights against the
  true mesh;
* ``s2d_mm`` / ``pca220_mm``: S2D-Dec's and PCA-220's (fitted on the training frames, every 8th) dense
  errors on the same frames; ``kinds``: every kind with both weight sources (dense output, landmarks).

GLB sizes by frame count come from :func:`glb_sizes_by_frames` (``benchmarks.glb_sizes`` on the same bundle). The picture is ``docs/img/arkit_heldout.png``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results" / "arkit.json"
DOC = REPO / "docs" / "arkit.md"
PICTURE = REPO / "docs" / "img" / "arkit_heldout.png"


# ------------------------------------------------------------------------------ GLB sizes (slot)
GLB_FRAMES = (30, 88, 300, 3000)


def glb_sizes_by_frames(fm) -> dict | None:
    """GLB sizes and errors by frame count on the measured bundle (:func:`benchmarks.glb_sizes.measure_glb_sizes`:
    the per-frame layout against the compact basis, plain and quantized, each file read back)."""
    from .glb_sizes import measure_glb_sizes

    return measure_glb_sizes(GLB_FRAMES, models=fm.bundle.directory)


# ------------------------------------------------------------------------------------- measuring
def measure(models: Path | None, rig_name: str, preset_name: str, subjects: int, frame_step: int, seed: int,
            threads: int) -> tuple[dict, dict]:
    """(results, arrays for the picture)."""
    from facemotion_runtime import FaceMotion
    from facemotion_runtime.arkit_rig import arkit_weights
    from facemotion_runtime.decoder_open import open_decoder

    from export.build_kinds import PCA_FRAME_STEP, thin_data
    from export.score_kinds import score_kinds
    from training.data.synth.heldout import heldout_frames
    from training.data.synth.presets import cached_preset, get_preset, get_rig
    from training.s2d.baselines import PCA3DMM

    t0 = time.time()
    fm = FaceMotion.load(models, threads=threads)
    bundle = fm.bundle
    rig, preset = get_rig(rig_name), get_preset(preset_name)
    arkit = bundle.arkit_rig()
    if arkit is None:
        sys.exit(f"benchmarks.arkit: {bundle.directory} has no rig.npz; build the models with "
                 "python -m export.build_default_models")
    print(f"held-out: {subjects} subjects of seed {seed} x {len(preset.labels)} labels", file=sys.stderr)
    held = heldout_frames(rig, preset.labels, preset.recipes, subjects=subjects, seed=seed, frame_step=frame_step)
    print("PCA-220 on the training frames", file=sys.stderr)
    pca = PCA3DMM(k=220).fit(thin_data(cached_preset(preset_name, rig, seed=0, progress=False), PCA_FRAME_STEP))
    decoders = {k: open_decoder(bundle, k) for k in bundle.decoder_kinds}
    print(f"scoring {', '.join(decoders)} on {len(held)} frames", file=sys.stderr)
    scores = score_kinds(decoders, held, arkit, {"pca220": pca.predict})
    default = bundle.default_decoder
    src = bundle.decoders["kinds"][default].get("blendshapes", "dense") if default != "rig" else "landmarks"
    res = {
        "weight_mae": scores[default][src]["weight_mae"],
        "rig_from_weights_mm": scores[default][src]["rig_from_weights_mm"],
        "s2d_mm": scores["s2d"]["dense_mm"], "pca220_mm": scores["pca220_mm"],
        "default_decoder": default, "weights_from": src, "dense_mm_default": scores[default]["dense_mm"],
        "kinds": {k: scores[k] for k in decoders},
        "settings": bundle.decoders["kinds"],
        "rig_true_weights_mm": scores["rig_true_weights_mm"],
        "weights_from_true_dense_mae": scores["weights_from_true_dense_mae"],
        "per_shape_weight_mae": scores["per_shape_weight_mae"], "true_weight_mean": scores["true_weight_mean"],
        "heldout": {"rig": rig_name, "preset": preset_name, "subjects": subjects, "seed": seed,
                    "frame_step": frame_step, "frames": len(held), "truth": "clean (no sensor noise)"},
        "pca_train": {"frame_step": PCA_FRAME_STEP, "components": int(pca.n_components_)},
        "models": str(bundle.directory), "glb": glb_sizes_by_frames(fm),
        # what was measured (the generator plays no part): compare with models/manifest.json
        "model_sha256": {n: bundle.manifest["files"][n]["sha256"] for n in (
            "decoder.onnx", "face.ply", "rig.npz", "linear.npz", "landmark_fit.npz") if n in bundle.manifest["files"]},
        "command": "python -m benchmarks.arkit " + " ".join(sys.argv[1:]), "seconds": None,
    }
    # a few apex frames for the picture: truth, rig from solved weights, S2D-Dec
    picks = [i for lab in ("high_smile", "mouth_open", "surprise", "eyebrow") if lab in held.labels
             for i in [_apex(held, lab)]]
    lm = held.landmark[picks]
    dec = decoders[default]
    w = dec.weights_from_landmarks(lm) if src == "landmarks" else dec.blendshapes(lm, dec.decode(lm))
    arrays = {"labels": [held.labels[i] for i in picks], "truth": held.dense[picks],
              "rig": arkit.evaluate(w), "s2d": decoders["s2d"].decode(lm),
              "neutral": held.neutrals[held.subject[picks]], "faces": np.asarray(rig.faces),
              "weights": w, "true_weights": arkit_weights(held.shape_names, held.weights[picks])}
    res["seconds"] = round(time.time() - t0, 1)
    return res, arrays


def _apex(held, label: str) -> int:
    """The frame of ``label`` (first subject) with the largest mean displacement."""
    idx = np.nonzero(np.asarray(held.labels) == label)[0]
    idx = idx[held.subject[idx] == held.subject[idx[0]]]
    return int(idx[np.argmax(np.linalg.norm(held.dense[idx], axis=-1).mean(1))])


def main(argv: list[str] | None = None) -> None:
    from .arkit_report import picture, write_doc

    ap = argparse.ArgumentParser(prog="python -m benchmarks.arkit", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=None, help="models folder (default: the bundled models)")
    ap.add_argument("--rig", default="ict")
    ap.add_argument("--preset", default="coma-emotions")
    ap.add_argument("--subjects", type=int, default=6)
    ap.add_argument("--frame-step", type=int, default=6)
    ap.add_argument("--seed", type=int, default=1000, help="held-out subjects' seed (the models train on seed 0)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--doc", type=Path, default=DOC)
    ap.add_argument("--picture", type=Path, default=PICTURE)
    a = ap.parse_args(argv)
    res, arrays = measure(a.models, a.rig, a.preset, a.subjects, a.frame_step, a.seed, a.threads)
    a.results.parent.mkdir(parents=True, exist_ok=True)
    a.results.write_text(json.dumps(res, indent=1) + "\n")
    picture(arrays, a.picture)
    write_doc(res, a.doc, a.picture)
    print(json.dumps({k: res[k] for k in ("weight_mae", "rig_from_weights_mm", "s2d_mm", "pca220_mm",
                                          "default_decoder")}, indent=1))


if __name__ == "__main__":
    main()
