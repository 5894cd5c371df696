"""``docs/fit.md``, ``docs/results/fit.json`` and ``docs/img/fit_errors.png`` from :func:`benchmarks.fit.run`.

Every number in the page comes from the results dict; the prose only says how to read them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path

VMAX_MM = 1.0  # colour scale of the error pictures


def _picture(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from facemotion_runtime.preview import render

    names = list(rows)
    fig, axes = plt.subplots(2, len(names), figsize=(2.4 * len(names), 5.2), dpi=90, squeeze=False)
    for i, name in enumerate(names):
        v, f = rows[name]["_mesh"]
        for j, view in enumerate(("front", "side")):
            img = render(v, f, size=(240, 240), view=view, colors=np.minimum(rows[name]["_per_vertex"], VMAX_MM),
                         cmap="magma", vmin=0.0, vmax=VMAX_MM)
            axes[j, i].imshow(img)
            axes[j, i].axis("off")
        axes[0, i].set_title(f"{name}\nmean {rows[name]['mean_mm']:.2f} / p95 {rows[name]['p95_mm']:.2f} mm",
                             fontsize=7)
    sm = matplotlib.cm.ScalarMappable(cmap="magma", norm=matplotlib.colors.Normalize(0, VMAX_MM))
    fig.colorbar(sm, ax=axes, fraction=0.02, label="mean error over the sequence (mm)")
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def _auto_note(r: dict) -> str:
    rows = [x for k, x in r["remeshings"].items() if k.endswith("+auto_alignment")]
    g = r["goals"]
    if rows and not all(x["mean_mm"] <= g["mean_mm"] and x["p95_mm"] <= g["p95_mm"] for x in rows):
        return " (it misses the goal, mostly around the mouth and jaw: give landmarks for the best result)"
    return ""


def _markdown(r: dict) -> str:
    g = r["goals"]
    lines = [
        "# Fitting your own mesh: accuracy and speed",
        "",
        "Written by `python -m benchmarks.fit` (numbers in `docs/results/fit.json`, from the same run).",
        "",
        "`facemotion fit` registers the bundled face onto a mesh of any topology (similarity from 68 landmarks,",
        "Laplacian-regularised ICP: `facemotion_runtime.fit_register`), then maps every user vertex to a",
        "template triangle (barycentric weights + offset). Animating the fitted face = animating the fitted",
        "template + one gather-and-blend per frame (`FittedFace.map`).",
        "",
        "## Accuracy",
        "",
        f"An ICT-FaceKit identity (seed {r['identity_seed']}: neutral + 100 identity modes x N(0, 1)) re-meshed,",
        f"moved to another pose ({r['pose']['degrees']} deg, {r['pose']['shift_mm']} mm), fitted, and animated "
        f"through the fit over `{' -> '.join(r['sequence'])}` ({r['frames']} frames), against the same",
        "sequence made on the identity in its own topology and carried to the re-meshed vertices by the known",
        "correspondence (closest point on the identity). So the error is the fit and the transfer alone.",
        "Both animations are the bundle's own pipeline (models/, the ICT-FaceKit default bundle): "
        "`FaceMotion.generate` on the identity in its own (ICT) topology is the truth, and "
        "`FaceMotion.generate(mesh=fitted)` on the fitted face is what is measured.",
        f"Goal: mean <= {g['mean_mm']} mm, p95 <= {g['p95_mm']} mm. Landmarks are the 68 points of the",
        "identity, except where the row says `noisy_landmarks` (N(0, 1 mm) per coordinate) or `auto_alignment`",
        "(no landmarks).",
        "",
        "| re-meshing | vertices | mean (mm) | p95 (mm) | max (mm) | vertices > 1 mm | fit (s) | goal met |",
        "|---|---:|---:|---:|---:|---:|---:|:---:|",
    ]
    for name, x in r["remeshings"].items():
        met = x["mean_mm"] <= g["mean_mm"] and x["p95_mm"] <= g["p95_mm"]
        unsure = " (said unsure)" if x.get("unsure") else ""
        lines.append(f"| {name}{unsure} | {x['vertices']:,} | {x['mean_mm']:.3f} | {x['p95_mm']:.3f} | "
                     f"{x['max_mm']:.2f} | {x['over_1mm']:,} | {x['fit_s']:.1f} | {'yes' if met else 'no'} |")
    lines += ["", "How to read it: `max` is the worst vertex over the sequence and `vertices > 1 mm` counts the "
              "vertices whose mean error is above 1 mm (the picture shows where they are); "
              "`+nricp_amberg` is the same fit with trimesh's `registration.nricp_amberg` (default schedule) in "
              "place of ours (same similarity, same correspondence step), the comparison behind the choice; "
              "`+auto_alignment` is the fit without landmarks (a similarity ICP from 48 start rotations, refined "
              "point-to-plane on the face proper, then two registrations, the second from the 68 landmarks the "
              "first found; `landmark_shift_mm` in the JSON is how far the first moved them)" + _auto_note(r) + ".",
              ""]
    others = r.get("other_identities_auto", {})
    if others:
        lines += ["The automatic alignment on other identities (seeds of the same identity model), where it must "
                  "either meet the goal or say it is unsure (a `FitWarning` that says how to give landmarks):", "",
                  "| identity / re-meshing | vertices | mean (mm) | p95 (mm) | goal met | said unsure |",
                  "|---|---:|---:|---:|:---:|:---:|"]
        for name, x in others.items():
            met = x["mean_mm"] <= g["mean_mm"] and x["p95_mm"] <= g["p95_mm"]
            lines.append(f"| {name} | {x['vertices']:,} | {x['mean_mm']:.3f} | {x['p95_mm']:.3f} | "
                         f"{'yes' if met else 'no'} | {'yes' if x['unsure'] else 'no'} |")
        lines.append("")
    lines += ["![per-vertex error, mean over the sequence](img/fit_errors.png)", "",
              "Per-vertex error (mean over the sequence), front and side; the colour scale ends at "
              f"{VMAX_MM} mm.", ""]
    warned = {k: v["warnings"] for k, v in r["remeshings"].items() if v["warnings"]}
    if warned:
        lines += ["Warnings the fit gave:", ""] + [f"- {k}: {'; '.join(w)}" for k, w in warned.items()] + [""]
    s = r["speed"]
    lines += ["## Speed", ""]
    if "fit_50k" in s:
        f = s["fit_50k"]
        lines.append(f"Fitting a {f['vertices']:,}-vertex head on {f['threads']} thread: **{f['seconds']:.1f} s** "
                     f"(goal < {g['fit_50k_s']:.0f} s).")
        lines.append("")
    a = s["animation"]
    m = a["ms_per_frame"]
    lines += [f"`generate()` of the {a['frames']}-frame sequence (bundled models, 1 thread, median of {a['repeats']}, "
              "side by side):", "",
              "| | ms per frame |", "|---|---:|",
              f"| template ({a['template_vertices']:,} vertices) | {m['template']:.3f} |",
              f"| fitted face ({a['fitted_vertices']:,} vertices) | {m['fitted']:.3f} |",
              f"| the gather-and-blend alone (`FittedFace.map`) | {m['map']:.3f} |", "",
              f"Overhead of a fitted face: {a['overhead_ms_per_frame']:.3f} ms per frame, against "
              f"{m['map']:.3f} ms for one gather-and-blend.", ""]
    return "\n".join(lines)


def write_report(result: dict, rows: dict, folder: Path) -> None:
    """Write the JSON, the page and the picture under ``folder`` (docs/ for a full run)."""
    (folder / "results").mkdir(parents=True, exist_ok=True)
    (folder / "img").mkdir(parents=True, exist_ok=True)
    with atomic_path(folder / "results" / "fit.json") as tmp:
        tmp.write_text(json.dumps(result, indent=1))
    _picture(rows, folder / "img" / "fit_errors.png")
    with atomic_path(folder / "fit.md") as tmp:
        tmp.write_text(_markdown(result))
    print(f"wrote {folder / 'fit.md'}, {folder / 'results' / 'fit.json'}, {folder / 'img' / 'fit_errors.png'}")
