"""How far a bundle's generated transitions spread per label pair, beside its real training transitions.

``python -m export.generator_spread models/generator.onnx --transitions WORK/transitions.npz``

The shipped generator is trained on every subject, so it has no held-out subjects to be scored on
(``docs/gan.md`` scores the same recipe on held-out subjects). This is the in-sample check the build
writes beside its parity numbers (``docs/results/export_parity.json``, ``generator_spread``): for every
label pair with at least two real (not augmented) training transitions, ``samples`` transitions through the runtime's
composition (:func:`facemotion_runtime.compose.transition`, played on the mean training neutral) against
those real transitions; mean pairwise distance, mm on the reference face.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from facemotion_runtime.compose import onnx_callable, transition
from facemotion_runtime.session import OnnxModel

from training.data.transitions import Transitions
from training.gan import metrics
from training.gan.evaldata import displacements, reference_face


def generator_spread(onnx_path: str | Path, trans: Transitions, samples: int = 16, seed: int = 0) -> dict:
    """Generated vs real diversity (mm) averaged over the pairs with at least two real transitions."""
    gen = onnx_callable(OnnxModel(Path(onnx_path), threads=1))
    ref, scale = reference_face(trans), trans.neutral_scale_mm
    disp = displacements(trans)
    gen_div, real_div = [], []
    is_real = trans.origin == "real"
    pairs = sorted({(int(a), int(b)) for a, b in zip(trans.start[is_real], trans.end[is_real])})
    for i, (a, b) in enumerate(pairs):
        real = disp[(trans.start == a) & (trans.end == b) & is_real]
        if len(real) < 2:
            continue
        g = transition(gen, ref, a, b, seed * 100000 + i, trans.labels, trans.prototypes, count=samples) - ref
        gen_div.append(metrics.mean_pairwise(g) * scale)
        real_div.append(metrics.mean_pairwise(real) * scale)
    g, r = float(np.mean(gen_div)), float(np.mean(real_div))
    return {"pairs": len(gen_div), "samples_per_pair": samples, "generated_diversity_mm": g, "real_diversity_mm": r,
            "diversity_ratio": g / r, "scored_on": "the training transitions (in-sample; held-out scores: docs/gan.md)"}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m export.generator_spread", description=__doc__.splitlines()[0])
    ap.add_argument("generator", type=Path, help="generator.onnx")
    ap.add_argument("--transitions", type=Path, required=True,
                    help="its training transitions (the shipped bundle's: <cache>/default-models/"
                         "seed0-ict-coma-emotions/transitions.npz, written by export.build_default_models)")
    ap.add_argument("--samples", type=int, default=16)
    args = ap.parse_args(argv)
    print(json.dumps(generator_spread(args.generator, Transitions.load(args.transitions), args.samples), indent=1))


if __name__ == "__main__":
    main()
