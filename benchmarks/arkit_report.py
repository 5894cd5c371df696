"""The picture and the Markdown page of :mod:`benchmarks.arkit` (numbers from its results, never typed)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def picture(arrays: dict, path: Path) -> Path:
    """Rows: true mesh, rig driven by the solved ARKit weights (error colours), S2D-Dec (error colours);
    one column per held-out apex frame; below, the solved against the true weights of the first frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from facemotion_runtime.preview import render

    labels, faces = arrays["labels"], arrays["faces"]
    n = len(labels)
    vmax = 3.0
    fig = plt.figure(figsize=(3.0 * n, 11.5))
    grid = fig.add_gridspec(4, n, height_ratios=[1, 1, 1, 0.9])
    rows = (("truth (held-out subject)", arrays["truth"], None),
            ("rig from solved ARKit weights", arrays["rig"], arrays["truth"]),
            ("S2D-Dec", arrays["s2d"], arrays["truth"]))
    for r, (title, disp, ref) in enumerate(rows):
        for c in range(n):
            verts = arrays["neutral"][c] + disp[c]
            colors = None if ref is None else np.linalg.norm(disp[c] - ref[c], axis=-1)
            img = render(verts, faces, size=(300, 300), colors=colors, cmap="magma", vmin=0.0, vmax=vmax)
            ax = fig.add_subplot(grid[r, c])
            ax.imshow(img)
            ax.set_xticks([])
            ax.set_yticks([])
            extra = "" if colors is None else f"\nmean error {colors.mean():.2f} mm"
            ax.set_title(f"{labels[c]}: {title}{extra}", fontsize=8)
    from facemotion_runtime.arkit_names import ARKIT_NAMES

    ax = fig.add_subplot(grid[3, :])
    x = np.arange(len(ARKIT_NAMES))
    ax.bar(x - 0.2, arrays["true_weights"][0], 0.4, label="true", color="#555555")
    ax.bar(x + 0.2, arrays["weights"][0], 0.4, label="solved", color="#d95f02")
    ax.set_xticks(x)
    ax.set_xticklabels(ARKIT_NAMES, rotation=90, fontsize=6)
    ax.set_ylim(0, 1)
    ax.set_ylabel("weight")
    ax.set_title(f"ARKit weights of the '{labels[0]}' frame: true vs solved", fontsize=9)
    ax.legend(fontsize=8)
    fig.suptitle(f"Held-out subject, apex frames; error colour scale 0-{vmax:g} mm", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _fmt(v) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def write_doc(res: dict, path: Path, picture_path: Path) -> Path:
    """``docs/arkit.md`` from the results dict."""
    h = res["heldout"]
    L = ["# ARKit blendshapes and decoder kinds", "",
         f"*Written by `{res['command']}` ({res['seconds']} s) from `docs/results/arkit.json`; "
         "do not edit by hand.*", "",
         f"Held-out data: {h['subjects']} new synthetic subjects of rig `{h['rig']}` (seed {h['seed']}; the shipped "
         f"models were trained on seed 0), every label of preset `{h['preset']}`, every {h['frame_step']}th frame: "
         f"{h['frames']} frames with known rig weights; truth {h['truth']}. Errors are mean per-vertex distances "
         "in mm over all vertices and frames; weight errors are mean |w - w_true| over the 52 ARKit weights.", "",
         "| measure | value |", "|---|---|",
         f"| default decoder kind | `{res['default_decoder']}` (dense {_fmt(res['dense_mm_default'])} mm) |",
         f"| `weight_mae` (default kind, weights from {res['weights_from']}) | {_fmt(res['weight_mae'])} |",
         f"| `rig_from_weights_mm` (rig driven by those weights vs true mesh) | {_fmt(res['rig_from_weights_mm'])} |",
         f"| `s2d_mm` (S2D-Dec) | {_fmt(res['s2d_mm'])} |",
         f"| `pca220_mm` (PCA-220 fitted to the landmarks) | {_fmt(res['pca220_mm'])} |",
         f"| rig driven by the *true* weights (representation floor) | {_fmt(res['rig_true_weights_mm'])} |",
         f"| weights solved from the *true* dense displacements | {_fmt(res['weights_from_true_dense_mae'])} |", "",
         "## How the weights are made", "",
         "- **Names.** ICT-FaceKit's 53 shapes map onto Apple's 52 (`facemotion_runtime.arkit_rig`): "
         "`...Left`/`...Right` are ICT's `..._L`/`..._R` (the subject's own sides); ICT splits `browInnerUp` and "
         "`cheekPuff` into `_L`/`_R`, which become one ARKit shape each, the pair driven together by one weight "
         "(delta = L + R; a true weight is the mean of the two sides); ICT has no `tongueOut` (no tongue in the "
         "mesh): its shape is zero and its weight always 0.",
         "- **Solver.** Bounded least squares, weights in [0, 1], vectorised over frames "
         "(`facemotion_runtime.arkit_solve`: primal-dual active set on precomputed normal equations, FISTA "
         "fallback; tested against `scipy.optimize.lsq_linear`), numpy only.",
         "- **Source.** Each kind solves from its dense output or from the 68 landmarks, whichever the build "
         "measured as closer to the true weights: " + ", ".join(
             f"`{k}` from {v.get('blendshapes', 'dense') if k != 'rig' else 'landmarks'}"
             for k, v in res.get("settings", {}).items()) + ". The `rig` kind *is* the landmark solve.",
         "- **What the landmarks cannot see.** `tongueOut` (no shape) is always 0; in the landmark solve "
         "these shapes are pinned to 0 (chosen on validation takes by the build): "
         + ", ".join(f"`{n}`" for n in res.get("settings", {}).get("rig", {}).get("unseen", [])) +
         ". The eye-gaze shapes of ICT-FaceKit only move the eyelids (there are no eyeballs in the mesh) and "
         "no label of the generator looks around, so a gaze weight from the landmarks would only be the "
         "eyelids' blink/squint motion mis-attributed.", "",
         "## Every kind, both weight sources", "",
         "| kind | dense mm | weights from landmarks: MAE / rig mm | weights from dense output: MAE / rig mm |",
         "|---|---|---|---|"]
    for k, s in res["kinds"].items():
        lmk, den = s.get("landmarks", {}), s.get("dense", {})
        L.append(f"| `{k}` | {_fmt(s['dense_mm'])} | {_fmt(lmk.get('weight_mae'))} / "
                 f"{_fmt(lmk.get('rig_from_weights_mm'))} | {_fmt(den.get('weight_mae'))} / "
                 f"{_fmt(den.get('rig_from_weights_mm'))} |")
    ps = res["per_shape_weight_mae"]
    worst_key = "rig.landmarks" if "rig.landmarks" in ps else next(iter(ps))
    worst = sorted(ps[worst_key].items(), key=lambda kv: -kv[1])[:8]
    L += ["", "## Which shapes the landmarks see", "",
          "Per-shape weight error of the landmark solve (worst eight) beside the solve from the true dense "
          "displacements and the shape's mean true weight:", "",
          "| shape | from landmarks | from true dense | mean true weight |", "|---|---|---|---|"]
    for name, v in worst:
        L.append(f"| `{name}` | {v:.4f} | {ps['weights_from_true_dense'][name]:.4f} | {res['true_weight_mean'][name]:.4f} |")
    rel = Path(os.path.relpath(picture_path.resolve(), path.resolve().parent)).as_posix()
    L += ["", f"![held-out frames: truth, rig from solved weights, S2D-Dec]({rel})", "",
          "*Top: apex frames of a held-out subject. Middle: the face's rig driven by the ARKit weights the default "
          "kind solves (colour: per-vertex error). Bottom: S2D-Dec. Below: the solved against the true weights "
          "of the first frame.*", ""]
    L += ["## A retargeted character", "",
          "ARKit weights drive any character whose morph targets carry ARKit names (`facemotion retarget`, "
          "README \"Drive your own character\"; formats and tests in [arkit_files.md](arkit_files.md)).", "",
          "![A retargeted character](img/retarget_frames.png)", "",
          "*An ICT-FaceKit identity other than the default face, its ARKit shapes as Maya-style morph targets, "
          "retargeted and rendered from the written file's animation (`python -m benchmarks.retarget_picture`).*",
          ""]
    glb = res.get("glb")
    L += ["## GLB sizes by frame count", ""]
    if not glb:
        L += ["Not measured in this run.", ""]
    else:
        L += ["The dense sequence of the default kind written three ways (`benchmarks.glb_sizes`, each file read "
              "back): one morph target per frame (`glb-frames`, the earlier writer), the compact basis, and the "
              "compact basis with `KHR_mesh_quantization` (the default `.glb`). Error: the largest per-vertex "
              "distance to the dense frames.", "",
              "| frames | per frame (MB) | compact (MB, rank, max mm) | quantized (MB, rank, max mm) | ratio |",
              "|---:|---:|---:|---:|---:|"]
        for r in glb["rows"]:
            L.append(f"| {r['frames']} | {r['today_bytes'] / 1e6:.2f} | {r['compact_bytes'] / 1e6:.2f}, "
                     f"{r['compact_rank']}, {r['compact_max_error_mm']:.3f} | {r['compact_q_bytes'] / 1e6:.2f}, "
                     f"{r['compact_q_rank']}, {r['compact_q_max_error_mm']:.3f} | {r['compact_q_ratio']:.1f}x |")
        L.append("")
    path.write_text("\n".join(L))
    return path
