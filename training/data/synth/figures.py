"""Renders of synthesised frames for ``docs/data.md`` (PNG under ``docs/img/``)::

    python -m training.data.synth.figures --rig ict

* ``synth_apex_<rig>.png``: apex frames of 4 subjects x 6 CoMA-like labels (identity and style differ);
* ``synth_sequence_<rig>.png``: one ``mouth_extreme`` take, every ~10th frame (neutral -> apex -> neutral);
* ``synth_transfer_<rig>.png``: the same ``high_smile`` weights on 3 subjects, coloured by how far (mm)
  deformation transfer moves each vertex away from the plain linear blendshape displacement.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from facemotion_runtime import preview

from ..recipes import COMA_RECIPES, recipe_weights
from ..rig_files import repo_root
from .generate import Synthesiser, synthesise
from .presets import get_rig

LABELS = ["neutral", "eyebrow", "high_smile", "mouth_extreme", "mouth_side", "cheeks_in"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rig", default="ict")
    ap.add_argument("--out", type=Path, default=repo_root() / "docs" / "img")
    args = ap.parse_args(argv)
    rig = get_rig(args.rig)
    args.out.mkdir(parents=True, exist_ok=True)
    data = synthesise(rig, 4, LABELS, seed=0, progress=False)
    apex = np.stack([t.vertices[t.apex] for t in data.takes])
    names = [f"{t.subject} {t.label}" for t in data.takes]
    print(preview.contact_sheet(apex, rig.faces, args.out / f"synth_apex_{rig.name}.png", cols=len(LABELS),
                                step=1, labels=names, size=(140, 160)))
    take = next(t for t in data.takes if t.label == "mouth_extreme")
    pick = np.linspace(0, len(take.vertices) - 1, 12).round().astype(int)
    print(preview.contact_sheet(take.vertices[pick], rig.faces, args.out / f"synth_sequence_{rig.name}.png",
                                cols=6, step=1, labels=[f"{take.subject} frame {i} (apex {take.apex})" for i in pick],
                                size=(180, 200)))
    synth = Synthesiser(rig, noise_mm=0.0, jitter=0.0)
    lin = Synthesiser(rig, transfer=False, noise_mm=0.0, jitter=0.0)
    w = recipe_weights(rig, COMA_RECIPES["high_smile"])[None]
    frames, err = [], []
    for s in synth.subjects(3):
        v = synth.pose(s, w, None)[0]
        frames.append(v)
        err.append(np.linalg.norm(v - lin.pose(s, w, None)[0], axis=1))
    vmax = float(np.percentile(np.concatenate(err), 99.5))
    tiles = [preview.render(v, rig.faces, size=(220, 240), colors=e, vmin=0, vmax=vmax, cmap="magma")
             for v, e in zip(frames, err)]
    path = args.out / f"synth_transfer_{rig.name}.png"
    print(preview.save_png(np.concatenate(tiles, axis=1), path), f"(colour 0..{vmax:.2f} mm)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
