"""How close are augmented transitions to true ones? Synthetic ground truth vs the geodesic augmentation.

The synthesiser (:mod:`training.data.synth`) makes expression takes (neutral -> apex -> neutral) and true
A -> B transitions (``kind="transition"``) of the same subjects. :func:`compare` measures, per subject and
ordered pair, the distance (mm, on the subject's face) between the true transition (re-sampled to 30
frames) and

* ``augmented``: the geodesic augmentation of :mod:`training.data.augment`, and
* ``linear``: the naive baseline, a linear blend in time from the subject's apex A to its apex B,

as ``frame`` error (mean per-landmark distance per frame, averaged over the 30 frames), ``path`` error
(timing-free: each true frame to the nearest point of the candidate re-sampled to 300 frames) and
``mid`` error (the middle frame). Only landmarks are kept (``landmark_only``), so the data stay small.

Run ``python -m training.data.augment_eval`` to write ``docs/results/augment_transitions.json`` and the
figure ``docs/img/augment_transitions.png``.
"""

from __future__ import annotations

import argparse
import json
import zlib
from pathlib import Path

import numpy as np
from facemotion_runtime.srvf import resample_track
from tqdm.auto import tqdm

from .augment import (
    augmented_transitions,
    format_counts,
    mean_landmark_distance,
    real_transitions,
    select_closest,
)
from .dataset import FaceData, Take
from .transitions import Transitions

FRAMES = 30


def landmark_only(data: FaceData) -> FaceData:
    """The same takes with only the landmark vertices kept (landmarks become ``arange(k)``)."""
    lm = np.asarray(data.landmarks)
    takes = [Take(t.subject, t.label, t.vertices[:, lm], t.apex, t.kind, t.end_label) for t in data.takes]
    return FaceData(np.zeros((0, 3), np.int64), np.arange(len(lm)), {s: n[lm] for s, n in data.neutrals.items()},
                    takes, data.units, data.source + ":landmarks")


def synth_landmark_data(rig, n_subjects: int, labels: list[str], seed: int = 0,
                        progress: bool = True) -> tuple[FaceData, FaceData]:
    """Expression takes and true transitions (every ordered non-neutral pair) of ``n_subjects``, landmarks only."""
    from .recipes import recipes_for
    from .synth.generate import Synthesiser

    recipes = recipes_for(labels)
    synth = Synthesiser(rig, seed=seed)
    lm = np.asarray(rig.landmarks)
    pairs = [(a, b) for a in labels[1:] for b in labels[1:] if a != b]
    expr, truth, neutrals = [], [], {}
    for sub in tqdm(synth.subjects(n_subjects), desc="synth subjects", disable=not progress):
        neutrals[sub.name] = synth.neutral(sub)[lm].astype(np.float32)
        for lab in labels[1:]:
            t = synth.take(sub, lab, recipes[lab])
            expr.append(Take(t.subject, t.label, t.vertices[:, lm], t.apex))
        for a, b in pairs:
            t = synth.transition(sub, a, b, recipes)
            truth.append(Take(t.subject, a, t.vertices[:, lm], None, "transition", b))
    empty = np.zeros((0, 3), np.int64)
    return (FaceData(empty, np.arange(len(lm)), neutrals, expr, "mm", f"synth:{rig.name}:landmarks"),
            FaceData(empty, np.arange(len(lm)), neutrals, truth, "mm", f"synth:{rig.name}:transitions"))


def _path_error(truth: np.ndarray, cand: np.ndarray, dense: int = 120) -> np.ndarray:
    """Per candidate (C, T, k, 3): mean over true frames (T, k, 3) of the distance to the nearest frame of
    the candidate re-sampled to ``dense`` frames (timing-free). Returns (C,)."""
    c = resample_track(cand, dense)  # (C, dense, k, 3)
    d = mean_landmark_distance(truth[None, :, None], c[:, None])  # (C, T, dense)
    return d.min(axis=2).mean(axis=1)


def compare(aug: Transitions, truth: FaceData) -> dict:
    """Errors (mm) of augmented vs linear-baseline transitions against the true ones (see module doc)."""
    mm = aug.tracks_mm()
    where: dict[tuple[str, int, int], list[int]] = {}
    for i, key in enumerate(zip(aug.subject.tolist(), aug.start.tolist(), aug.end.tolist())):
        if aug.origin[i] == "augmented":
            where.setdefault(key, []).append(i)
    rows: dict[str, list[np.ndarray]] = {f"{m}_{e}": [] for m in ("augmented", "linear") for e in ("frame", "path", "mid")}
    rows["apex_distance"] = []
    tau = np.linspace(0.0, 1.0, FRAMES)[:, None, None]
    for take in truth.takes:
        if take.kind != "transition":
            continue
        key = (take.subject, aug.labels.index(take.label), aug.labels.index(take.end_label))
        if key not in where:
            continue
        gt = resample_track(take.vertices.astype(np.float64), FRAMES)
        cand = mm[where[key]]  # (C, 30, k, 3): several candidates with cross-subject augmentation
        lin = cand[:, :1] + tau * (cand[:, -1:] - cand[:, :1])  # same apex ends as the augmentation
        for name, c in (("augmented", cand), ("linear", lin)):
            rows[f"{name}_frame"].append(mean_landmark_distance(gt, c).mean(axis=1))
            rows[f"{name}_path"].append(_path_error(gt, c))
            rows[f"{name}_mid"].append(mean_landmark_distance(gt[FRAMES // 2], c[:, FRAMES // 2]))
        rows["apex_distance"].append(np.full(len(cand), mean_landmark_distance(gt[0], gt[-1])))
    flat = {k: np.concatenate(v) for k, v in rows.items() if v}
    out: dict = {k: {"mean": float(np.mean(v)), "median": float(np.median(v))} for k, v in flat.items()}
    out["pairs_compared"] = int(len(flat.get("apex_distance", [])))  # (true transition, candidate) pairs
    return out


def plot(aug: Transitions, truth: FaceData, path: Path, n: int = 3, per: int = 5) -> Path:
    """For ``n`` transitions: frontal (x, y) paths of the ``per`` most-moving landmarks (true, augmented,
    linear; zoomed on them) and, below, the per-frame error of each candidate against the truth."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mm = aug.tracks_mm()
    takes = [t for t in truth.takes if t.kind == "transition"]
    picks = [takes[(i * (len(takes) // n) + 41 * i) % len(takes)] for i in range(n)]  # varied subjects/pairs
    fig, axes = plt.subplots(2, n, figsize=(4.2 * n, 6.6), gridspec_kw={"height_ratios": [2.2, 1]}, squeeze=False)
    for col, take in enumerate(picks):
        ax, ex = axes[0, col], axes[1, col]
        a, b = aug.labels.index(take.label), aug.labels.index(take.end_label)
        i = np.flatnonzero((aug.subject == take.subject) & (aug.start == a) & (aug.end == b)
                           & (aug.origin == "augmented"))[0]
        gt = resample_track(take.vertices.astype(np.float64), FRAMES)
        lin = mm[i, 0] + np.linspace(0, 1, FRAMES)[:, None, None] * (mm[i, -1] - mm[i, 0])
        moving = np.argsort(-np.linalg.norm(gt[-1] - gt[0], axis=-1))[:per]
        for j, lmk in enumerate(moving):
            lab = (lambda s: {"label": s}) if j == 0 else (lambda s: {})
            ax.plot(*gt[:, lmk, :2].T, "k-", lw=2.2, **lab("true"))
            ax.plot(*mm[i, :, lmk, :2].T, ".-", c="tab:red", lw=1.2, ms=3, **lab("augmented"))
            ax.plot(*lin[:, lmk, :2].T, "--", c="tab:blue", lw=1.2, **lab("linear A->B"))
            ax.plot(*gt[0, lmk, :2], "o", c="tab:green", ms=5, **lab("apex A"))
            ax.plot(*gt[-1, lmk, :2], "s", c="tab:purple", ms=5, **lab("apex B"))
        ax.set_title(f"{take.subject}: {take.label} -> {take.end_label}", fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (mm)")
        ax.set_ylabel("y (mm)")
        ax.legend(fontsize=7)
        for name, c, style in (("augmented", mm[i], "-"), ("linear", lin, "--")):
            ex.plot(mean_landmark_distance(gt, c), style, label=name)
        ex.set_xlabel("frame")
        ex.set_ylabel("error vs true (mm)")
        ex.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def cached_synth(rig_name: str, n_subjects: int, labels: list[str], seed: int = 0) -> tuple[FaceData, FaceData]:
    """:func:`synth_landmark_data`, cached (landmarks only, a few MB) under ``<cache>/augment_eval/``."""
    from training.cache import cache_root

    from .synth.presets import SYNTH_VERSION, get_rig, rig_hash

    rig = get_rig(rig_name)
    key = f"{rig.name}-{rig_hash(rig)}-v{SYNTH_VERSION}-{n_subjects}-{len(labels)}-{zlib.crc32(' '.join(labels).encode())}-{seed}"
    folder = cache_root("augment_eval", create=True)
    paths = folder / f"{key}-takes.npz", folder / f"{key}-truth.npz"
    if all(p.is_file() for p in paths):
        return FaceData.load(paths[0]), FaceData.load(paths[1])
    data, truth = synth_landmark_data(rig, n_subjects, labels, seed)
    data.save(paths[0])
    truth.save(paths[1])
    return data, truth


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rig", default="ict", help="'ict' or 'ours' (training.data.synth.presets.get_rig)")
    p.add_argument("--subjects", type=int, default=12)
    p.add_argument("--labels", default="coma", choices=("coma", "emotions"))
    p.add_argument("--keep", type=float, default=0.5, help="keep_fraction of the own-subject selection")
    p.add_argument("--cross-keep", type=float, default=0.355,
                   help="keep_fraction of the cross-subject selection (0.355 of 19,008 ~ the paper's 6,740)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", default="docs/results/augment_transitions.json")
    p.add_argument("--figure", default="docs/img/augment_transitions.png")
    args = p.parse_args(argv)
    from .recipes import COMA_LABELS, EMOTION_LABELS

    labels = COMA_LABELS if args.labels == "coma" else EMOTION_LABELS
    data, truth = cached_synth(args.rig, args.subjects, labels, args.seed)
    real, _ = real_transitions(data, labels)
    result: dict = {"rig": args.rig, "labels": args.labels, "subjects": args.subjects, "seed": args.seed,
                    "real": int(len(real)), "true_transitions": len(truth.takes)}
    for mode, cross, keep in (("own", False, args.keep), ("cross_subject", True, args.cross_keep)):
        every = augmented_transitions(real, cross_subject=cross)
        kept = select_closest(every, keep)
        print(mode, format_counts(Transitions.concat([real, kept])).split("\n")[0])
        result[mode] = {"keep_fraction": keep, "augmented_all": int(len(every)), "augmented_kept": int(len(kept)),
                        "training_set": int(len(real) + len(kept)),
                        "all_vs_truth_mm": compare(every, truth), "kept_vs_truth_mm": compare(kept, truth)}
        if not cross:
            plot(every, truth, Path(args.figure))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
