"""Render the procedural face rig for the docs: neutral, expressions, identities, landmarks.

    python -m training.data.render_rig [--out docs/img]

writes ``rig_neutral.png`` (front, three-quarter, side), ``rig_expressions.png`` (a labelled contact
sheet of expressions at weight 1), ``rig_identities.png`` (six random subjects, N(0, 1) identity
coefficients, fixed seed) and ``rig_landmarks.png`` (the 68 landmarks on the neutral).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from facemotion_runtime import preview

from training.data.procedural import make_rig

EXPRESSIONS: list[tuple[str, dict[str, float]]] = [
    ("neutral", {}),
    ("jawOpen", {"jawOpen": 1.0}),
    ("mouthSmile", {"mouthSmile_L": 1.0, "mouthSmile_R": 1.0}),
    ("browInnerUp", {"browInnerUp_L": 1.0, "browInnerUp_R": 1.0}),
    ("eyeBlink", {"eyeBlink_L": 1.0, "eyeBlink_R": 1.0}),
    ("mouthPucker", {"mouthPucker": 1.0}),
    ("mouthFunnel", {"mouthFunnel": 1.0}),
    ("cheekPuff", {"cheekPuff_L": 1.0, "cheekPuff_R": 1.0}),
    ("browDown", {"browDown_L": 1.0, "browDown_R": 1.0}),
    ("noseSneer+mouthUpperUp", {"noseSneer_L": 1.0, "noseSneer_R": 1.0, "mouthUpperUp_L": 0.7,
                                "mouthUpperUp_R": 0.7}),
    ("mouthFrown+mouthStretch", {"mouthFrown_L": 1.0, "mouthFrown_R": 1.0, "mouthStretch_L": 0.5,
                                 "mouthStretch_R": 0.5}),
    ("jawLeft+mouthLeft", {"jawLeft": 1.0, "mouthLeft": 0.8}),
]


def _tile_row(images: list[np.ndarray]) -> np.ndarray:
    return np.concatenate(images, axis=1)


def render_all(out: Path) -> list[Path]:
    """Write the four renders into ``out``; returns their paths."""
    rig = make_rig()
    v, f = rig.neutral, rig.faces
    face = v[v[:, 1] > -118]  # camera bounds: the head without most of the neck
    paths = []
    views = [preview.render(v, f, view=view, size=(360, 400), fit=face)
             for view in ("front", "three_quarter", "side")]
    paths.append(preview.save_png(_tile_row(views), out / "rig_neutral.png"))

    weights = np.stack([rig.weights(w) for _, w in EXPRESSIONS])
    frames = v + rig.expression_deltas(weights)
    paths.append(preview.contact_sheet(frames, f, out / "rig_expressions.png", cols=6, step=1,
                                       labels=[n for n, _ in EXPRESSIONS], size=(220, 240), fit=face))

    rng = np.random.default_rng(7)
    subjects = np.stack([rig.subject_neutral(rng.normal(size=len(rig.identity_basis))) for _ in range(6)])
    paths.append(preview.contact_sheet(subjects, f, out / "rig_identities.png", cols=6, step=1,
                                       labels=[f"subject {i}" for i in range(6)], size=(220, 240),
                                       view="three_quarter", fit=subjects[:, v[:, 1] > -118].reshape(-1, 3)))

    lm = [preview.render(v, f, view=view, size=(400, 440), fit=face, landmarks=rig.landmarks)
          for view in ("front", "three_quarter")]
    paths.append(preview.save_png(_tile_row(lm), out / "rig_landmarks.png"))
    return paths


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/img"), help="output folder (default docs/img)")
    args = ap.parse_args(argv)
    for p in render_all(args.out):
        print(f"{p}  {p.stat().st_size // 1024} KB")


if __name__ == "__main__":
    main()
