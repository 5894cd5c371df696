"""Evaluate Motion3DGAN (paper Sec. 4.3, Table 5, Figs. 6-7) on rigs "ours" and "ict".

``python -m training.gan.evaluate [--quick] [--rigs ours,ict] [--runs DIR] [--iters N]``

Per rig: the CoMA-like data (:mod:`training.gan.evaldata`, 3 held-out subjects), a generator trained on
the other subjects (``DIR/<rig>/final.pt``; trained here with ``--iters`` if missing), then

* Specificity: 39 pairs (each start label with 3 end labels, fixed seed), 64 samples each, played on the
  reference face (normalised mean training neutral); per-frame distance to the nearest held-out transition
  of the pair (Fig. 6); the real spread: each held-out transition to its nearest other transition of the pair.
* Classification: a random forest on the training transitions (flattened displacement tracks, 156 pair
  classes) tested on the 2,496 generated samples; accuracy per pair, averaged.
* Composed sequences: 5 sequences of 3 transitions, 64 samples each, on each held-out subject from its
  ground-truth start; per-frame error against the synthesiser's apex-to-apex transitions (Fig. 7).
* Diversity: mean pairwise distance of the 64 samples of a pair, beside the real transitions' of the pair.

Distances: displacement tracks from the neutral, mean over landmarks of the Euclidean distance, in mm on
the reference face (normalised units x mean neutral scale). Writes ``docs/gan.md``, ``docs/results/gan.json``
and ``docs/img/gan_{specificity,composed}_<rig>.png``. ``--quick``: synthetic data, a tiny run (< 60 s).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

import training.cache

from . import metrics
from .evaldata import EvalData, displacements, rig_data, synthetic_data
from .generate import compose, torch_callable, transition
from .train import TrainConfig, load_checkpoint, load_generator, train

REPO = Path(__file__).resolve().parents[2]
SAMPLES = 64


def cache_root() -> Path:
    return training.cache.cache_root("gan")


def eval_pairs(num_labels: int, ends: int = 3, seed: int = 0) -> list[tuple[int, int]]:
    """Each start label with ``ends`` distinct end labels drawn with a fixed seed."""
    rng = np.random.default_rng(seed)
    return [(a, int(b)) for a in range(num_labels)
            for b in rng.choice([x for x in range(num_labels) if x != a], size=min(ends, num_labels - 1), replace=False)]


def evaluate_rig(data: EvalData, checkpoint: Path, samples: int = SAMPLES, seed: int = 0) -> dict:
    """All metrics of one rig; returns the result record (with per-frame curves)."""
    t0 = time.perf_counter()
    ck = load_checkpoint(checkpoint)
    gen = torch_callable(load_generator(ck))
    labels, protos, scale = data.train.labels, data.train.prototypes, data.train.neutral_scale_mm
    L = len(labels)
    ref = data.reference
    test_disp, train_disp = displacements(data.test), displacements(data.train)
    all_disp = np.concatenate([train_disp, test_disp])  # diversity of the real data: all subjects
    all_start = np.concatenate([data.train.start, data.test.start])
    all_end = np.concatenate([data.train.end, data.test.end])
    rf = metrics.fit_classifier(train_disp, metrics.pair_classes(data.train.start, data.train.end, L), seed,
                                trees=20 if samples < SAMPLES else 200)
    real_acc = float(np.mean(rf.predict(metrics.track_features(test_disp))
                             == metrics.pair_classes(data.test.start, data.test.end, L)))
    spec_curves, real_curves, accs, div, div_real, skipped = [], [], [], [], [], 0
    for i, (a, b) in enumerate(eval_pairs(L, seed=seed)):
        gen_disp = transition(gen, ref, a, b, seed * 100000 + i, labels, protos, count=samples) - ref
        pred = rf.predict(metrics.track_features(gen_disp))
        accs.append(float(np.mean(pred == a * L + b)))
        div.append(metrics.mean_pairwise(gen_disp) * scale)
        pool = all_disp[(all_start == a) & (all_end == b)]
        div_real.append(metrics.mean_pairwise(pool) * scale)
        held = test_disp[(data.test.start == a) & (data.test.end == b)]
        if len(held) == 0:
            skipped += 1
            continue
        spec_curves.append(metrics.nearest_curves(gen_disp, held).mean(axis=0) * scale)
        pair_train = train_disp[(data.train.start == a) & (data.train.end == b)]
        others = np.concatenate([pair_train, held])
        if len(others) > 1:
            d = metrics.frame_distances(held, others)
            tot, r = d.mean(-1), np.arange(len(held))
            tot[r, len(pair_train) + r] = np.inf  # not its own neighbour
            real_curves.append(d[r, np.argmin(tot, 1)].mean(axis=0) * scale)
    comp = []
    for j, c in enumerate(data.composed):
        tracks = compose(gen, c.neutral, list(c.labels), seed * 100000 + 5000 + j, labels, protos, count=samples,
                         start_config=c.track[0])
        comp.append(np.linalg.norm(tracks - c.track, axis=-1).mean(axis=(0, 2)) * scale)
    comp = np.mean(comp, axis=0)
    k = (len(comp) - 1) // 29
    by_transition = [float(comp[1 + 29 * t: 1 + 29 * (t + 1)].mean()) for t in range(k)]
    spec, real = np.mean(spec_curves, axis=0), np.mean(real_curves, axis=0) if real_curves else None
    return {
        "classification_mean": float(np.mean(accs)), "classification_real_test": real_acc,
        "specificity_mean_mm": float(spec.mean()), "specificity_real_mm": float(real.mean()) if real is not None
        else float("nan"), "composed_error_by_transition_mm": by_transition,
        "diversity_mm": float(np.nanmean(div)), "diversity_real_mm": float(np.nanmean(div_real)),
        "pairs": len(accs), "pairs_without_held_out": skipped, "samples_per_pair": samples,
        "curves": {"specificity": spec.tolist(), "specificity_real": None if real is None else real.tolist(),
                   "composed": comp.tolist()},
        "train_transitions": len(data.train), "test_transitions": len(data.test), "data_source": data.source,
        "train_command": ck.get("train_command"), "train_iterations": ck.get("iteration"),
        "train_config": {k: ck["config"][k] for k in ("lr", "batch", "n_critic", "gp_weight", "alpha_adv", "alpha_rec")},
        "train_cpu_wall_s": ck.get("wall_time_s"), "eval_wall_s": time.perf_counter() - t0,
    }


def plot(rec: dict, rig: str, img_dir: Path) -> list[Path]:
    """Fig. 6 (specificity per frame) and Fig. 7 (composed error per frame) of one rig."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img_dir.mkdir(parents=True, exist_ok=True)
    out = []
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    ax.plot(rec["curves"]["specificity"], label="generated -> nearest held-out")
    if rec["curves"]["specificity_real"]:
        ax.plot(rec["curves"]["specificity_real"], "--", label="held-out -> nearest other real")
    ax.set(xlabel="frame", ylabel="mean landmark distance (mm)", title=f"Specificity ({rig})")
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.append(img_dir / f"gan_specificity_{rig}.png")
    fig.savefig(out[-1])
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    comp = rec["curves"]["composed"]
    ax.plot(comp)
    for t in range(1, (len(comp) - 1) // 29):
        ax.axvline(29 * t, color="grey", lw=0.8, ls=":")
    ax.set(xlabel="frame", ylabel="error vs ground truth (mm)", title=f"Composed sequences ({rig})")
    fig.tight_layout()
    out.append(img_dir / f"gan_composed_{rig}.png")
    fig.savefig(out[-1])
    plt.close(fig)
    return out


def write_docs(results: dict, md: Path, command: str, quick: bool) -> None:
    """docs/gan.md: the Table 5 numbers, plots, commands and wall times."""
    from .report import render

    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(render(results, command, quick))


def run(rigs: list[str], quick: bool, runs: Path, iters: int, md: Path, json_path: Path, img_dir: Path,
        command: str, seed: int = 0, lr: float = 5e-4, batch: int = 64) -> dict:
    """Train where needed, evaluate each rig, write the JSON, the plots and the markdown."""
    results = {}
    for rig in rigs:
        t0 = time.perf_counter()
        if quick:
            data = synthetic_data(num_labels=4, subjects=4, per_pair=1, seed=seed)
            cfg = TrainConfig(iters=iters, batch=16, seed=seed, log_every=5, ckpt_every=10**9, n_critic=2)
        else:
            try:
                data = rig_data(rig, runs / rig)
            except Exception as exc:  # a missing rig (no ICT data, no procedural face) is skipped, said why
                print(f"skipping rig {rig}: {type(exc).__name__}: {exc}", file=sys.stderr)
                results[rig] = {"skipped": f"{type(exc).__name__}: {exc}"}
                continue
            cfg = TrainConfig(iters=iters, seed=seed, lr=lr, batch=batch)
        ckpt = runs / rig / "final.pt"
        if quick or not ckpt.is_file():
            cmd = (f"python -m training.gan.train --transitions {runs / rig / 'train.npz'} --out {runs / rig} "
                   f"--iters {cfg.iters} --batch {cfg.batch} --lr {cfg.lr} --seed {seed}")
            (runs / rig).mkdir(parents=True, exist_ok=True)
            data.train.save(runs / rig / "train.npz")
            train(data.train, runs / rig, cfg, command=cmd, progress=not quick)
        rec = evaluate_rig(data, ckpt, samples=8 if quick else SAMPLES, seed=seed)
        rec["data_wall_s"] = time.perf_counter() - t0 - rec["eval_wall_s"]
        rec["images"] = [str(p.relative_to(img_dir.parent.parent)) if p.is_relative_to(img_dir.parent.parent)
                         else str(p) for p in plot(rec, rig, img_dir)]
        results[rig] = rec
    json_path.parent.mkdir(parents=True, exist_ok=True)
    keys = ("classification_mean", "specificity_mean_mm", "specificity_real_mm", "composed_error_by_transition_mm",
            "diversity_mm", "diversity_real_mm")
    json_path.write_text(json.dumps({r: ({k: v[k] for k in keys} if "skipped" not in v else v)
                                     for r, v in results.items()}, indent=2) + "\n")
    (json_path.with_name(json_path.stem + "_detail.json")).write_text(json.dumps(results, indent=1) + "\n")
    write_docs(results, md, command, quick)
    return results


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.gan.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="synthetic data and a tiny run (< 60 s)")
    ap.add_argument("--rigs", default="ours,ict")
    ap.add_argument("--runs", type=Path, default=None, help="training runs / data cache (default <cache>/gan)")
    ap.add_argument("--iters", type=int, default=None, help="training iterations where a rig has no final.pt "
                    "(default 1600, about what the documented runs reached)")
    ap.add_argument("--lr", type=float, default=5e-4, help="learning rate of such a training run")
    ap.add_argument("--batch", type=int, default=64, help="batch of such a training run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--md", type=Path, default=REPO / "docs" / "gan.md")
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "gan.json")
    ap.add_argument("--img-dir", type=Path, default=REPO / "docs" / "img")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    rigs = ["synthetic"] if args.quick else [r for r in args.rigs.split(",") if r]
    runs = args.runs or (cache_root() / ("quick" if args.quick else ""))
    iters = args.iters if args.iters is not None else (15 if args.quick else 1600)
    command = "python -m training.gan.evaluate " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    res = run(rigs, args.quick, runs, iters, args.md, args.json, args.img_dir, command, args.seed, args.lr, args.batch)
    for rig, rec in res.items():
        if "skipped" in rec:
            print(f"{rig}: skipped ({rec['skipped']})")
        else:
            print(f"{rig}: accuracy {rec['classification_mean']:.3f}, specificity {rec['specificity_mean_mm']:.2f} mm "
                  f"(real {rec['specificity_real_mm']:.2f}), composed {np.round(rec['composed_error_by_transition_mm'], 2)}"
                  f" mm, diversity {rec['diversity_mm']:.2f} mm (real {rec['diversity_real_mm']:.2f})")


if __name__ == "__main__":
    main()
