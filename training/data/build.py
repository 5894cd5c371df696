"""Build a synthetic data set from the command line.

    python -m training.data.build --preset coma-like --rig ict --out DIR [--coma-layout] [--seed 0]
        [--frame-step 1] [--transitions all|A:B,C:D] [--augment]

Writes ``DIR/<preset>-<rig>-seed<seed>.npz`` (:class:`~training.data.dataset.FaceData`), with
``--transitions`` also ``DIR/<preset>-<rig>-seed<seed>-transitions.npz``, and with ``--coma-layout`` the
CoMA PLY tree under ``DIR/coma/`` (metres). ``--augment`` hands the expression data to
``training.data.augment.augment(data, labels, seed=..., apexes=...)`` (Motion3DGAN transitions) and
writes its result as ``...-augmented-transitions.npz``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from facemotion_runtime.errors import FaceMotionError

from .synth.coma_layout import write_coma_layout
from .synth.presets import PRESETS, RIGS, build_preset, get_preset, get_rig, preset_transitions


def parse_pairs(text: str, labels: list[str]) -> list[tuple[str, str]] | None:
    """``all`` -> None (every pair); ``a:b,c:d`` -> [(a, b), (c, d)] (labels checked)."""
    if text == "all":
        return None
    pairs = []
    for item in text.split(","):
        a, sep, b = item.partition(":")
        if not sep or a not in labels or b not in labels:
            raise FaceMotionError(f"bad transition {item!r}: write A:B with labels from {', '.join(labels)}")
        pairs.append((a, b))
    return pairs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.data.build", description=__doc__.split("\n")[0])
    ap.add_argument("--preset", required=True, choices=sorted(PRESETS))
    ap.add_argument("--rig", default="ours", help=f"{' | '.join(RIGS)} (default ours)")
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frame-step", type=int, default=1, help="keep every k-th frame (apex kept)")
    ap.add_argument("--coma-layout", action="store_true", help="also write the CoMA PLY tree under OUT/coma")
    ap.add_argument("--units", default="m", help="units of the CoMA PLY files (default m, like CoMA)")
    ap.add_argument("--transitions", default=None, help="'all' or A:B,C:D ground-truth apex-to-apex takes")
    ap.add_argument("--augment", action="store_true", help="run training.data.augment on the result")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    try:
        preset = get_preset(args.preset)
        pairs = parse_pairs(args.transitions, preset.labels) if args.transitions else None
        rig = get_rig(args.rig)
        stem = f"{args.preset}-{rig.name}-seed{args.seed}"
        t0 = time.perf_counter()
        data = build_preset(args.preset, rig, seed=args.seed, frame_step=args.frame_step, progress=not args.quiet)
        frames = sum(len(t.vertices) for t in data.takes)
        print(f"{stem}: {len(data.subjects)} subjects, {len(data.takes)} takes, {frames} frames, "
              f"{data.num_vertices} vertices, {time.perf_counter() - t0:.1f} s")
        print("wrote", data.save(args.out / f"{stem}.npz"))
        if args.coma_layout:
            print("wrote", write_coma_layout(data, args.out / "coma", units=args.units, progress=not args.quiet))
        if args.augment:  # hook: the augmentation module is another engineer's
            try:
                from . import augment
            except ImportError as exc:
                raise FaceMotionError(f"--augment needs training.data.augment ({exc})") from None
            apexes = {(t.subject, t.label): t.apex for t in data.takes if t.apex is not None}
            aug = augment.augment(data, preset.labels, seed=args.seed, apexes=apexes,
                                  progress=not args.quiet)
            print("wrote", aug.save(args.out / f"{stem}-augmented-transitions.npz"))
        if args.transitions:
            n_pairs = len(pairs) if pairs else len(preset.labels) * (len(preset.labels) - 1)
            num_vertices = data.num_vertices
            del data  # free the expression takes before building the transitions
            gb = preset.subjects * n_pairs * 30 * num_vertices * 12 / 1e9
            print(f"transitions: {preset.subjects} subjects x {n_pairs} pairs, ~{gb:.1f} GB in memory "
                  f"(about 3x that while saving)")
            tr = preset_transitions(args.preset, rig, pairs, seed=args.seed, progress=not args.quiet)
            print("wrote", tr.save(args.out / f"{stem}-transitions.npz"), f"({len(tr.takes)} transitions)")
    except FaceMotionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
