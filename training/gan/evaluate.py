"""Evaluate Motion3DGAN (paper Sec. 4.3, Table 5, Figs. 6-7) on rigs "ours" and "ict".

``python -m training.gan.evaluate [--quick] [--rigs ours,ict] [--runs DIR] [--iters N]``

Per rig: the CoMA-like data (:mod:`training.gan.evaldata`, 3 held-out subjects), a generator trained on
the other subjects only (``DIR/<rig>/final.pt``; trained here with ``--iters`` if missing) and its ONNX
export (``DIR/<rig>/generator.onnx``, :func:`export.export_generator.export_generator_checkpoint`). Both
are scored through the runtime's composition (:mod:`facemotion_runtime.compose`, what
``FaceMotion.generate`` runs): the ONNX file on onnxruntime (the path a user gets) and the checkpoint
wrapped by :func:`training.gan.generate.torch_callable` (the same numpy path). Metrics:

* Specificity: 39 pairs (each start label with 3 end labels, fixed seed), 64 samples each, played on the
  reference face (normalised mean training neutral); per-frame distance to the nearest held-out transition
  of the pair (Fig. 6); the real spread: each held-out transition to its nearest other transition of the pair.
* Classification: a random forest on the training transitions (flattened displacement tracks, 156 pair
  classes) tested on the 2,496 generated samples; accuracy per pair, averaged.
* Composed sequences: 5 sequences of 3 transitions and 5 of 10, 64 samples each, on each held-out subject
  from its ground-truth start; per-frame error against the synthesiser's apex-to-apex transitions (Fig. 7).
* Diversity: mean pairwise distance of the 64 samples of a pair, beside the real transitions' of the pair.

Distances: displacement tracks from the neutral, mean over landmarks of the Euclidean distance, in mm on
the reference face (normalised units x mean neutral scale). Writes ``docs/gan.md``, ``docs/results/gan.json`` (per rig the goal numbers of :func:`goals` on the
ONNX runtime path, then the details)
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
from facemotion_runtime.compose import GeneratorFn, compose, onnx_callable, transition
from facemotion_runtime.session import OnnxModel

import training.cache
from export.export_generator import export_generator_checkpoint

from . import metrics
from .baselines import pair_baselines
from .drift import drift_stats, standalone_error
from .evaldata import EvalData, displacements, rig_data, synthetic_data
from .generate import torch_callable
from .report import PATH_NAMES, render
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


def pair_tracks(gen: GeneratorFn, neutral: np.ndarray, labels: list[str], prototypes: np.ndarray, a: int, b: int,
                seed: int, samples: int) -> np.ndarray:
    """The ``samples`` generated tracks (samples, 30, 68, 3) of pair ``a -> b`` that the metrics score.

    The runtime's composition (:func:`facemotion_runtime.compose.transition`), played on ``neutral`` from
    ``a``'s start: row 0 is ``FaceMotion.landmark_track([a, b], seed=seed)`` on that face.
    """
    return transition(gen, neutral, a, b, seed, labels, prototypes, count=samples)


def composed_tracks(gen: GeneratorFn, neutral: np.ndarray, labels: list[str], prototypes: np.ndarray,
                    sequence: tuple[int, ...], seed: int, samples: int, start: np.ndarray | None = None,
                    anchor_apex: bool = True) -> np.ndarray:
    """The ``samples`` generated tracks (samples, 1 + 29 k, 68, 3) of a label sequence (runtime composition)."""
    return compose(gen, neutral, list(sequence), seed, labels, prototypes, count=samples, start=start,
                   anchor_apex=anchor_apex)


def composed_error(gen: GeneratorFn, composed: list, labels: list[str], prototypes: np.ndarray, seed: int,
                   samples: int, scale: float, anchor_apex: bool = True) -> np.ndarray:
    """Per-frame error (mm) of the composed sequences against their ground truth, mean over sequences and samples."""
    return np.mean([np.linalg.norm(composed_tracks(gen, c.neutral, labels, prototypes, c.labels, seed + j, samples,
                                                   start=c.track[0], anchor_apex=anchor_apex) - c.track,
                                   axis=-1).mean(axis=(0, 2)) * scale for j, c in enumerate(composed)], axis=0)


def by_transition(curve: np.ndarray) -> list[float]:
    """Mean of a composed error curve (1 + 29 k frames) over each transition's frames after its start."""
    return [float(curve[1 + 29 * t: 1 + 29 * (t + 1)].mean()) for t in range((len(curve) - 1) // 29)]


def onnx_generator(onnx_path: Path) -> GeneratorFn:
    """An exported generator on onnxruntime, as ``FaceMotion`` runs it (:class:`~facemotion_runtime.session.OnnxModel`)."""
    return onnx_callable(OnnxModel(onnx_path, threads=1))


def generators(checkpoint: Path, onnx_path: Path) -> dict[str, GeneratorFn]:
    """The two generator paths scored: the exported ONNX through onnxruntime, and the torch checkpoint."""
    return {"onnx_runtime": onnx_generator(onnx_path),
            "torch_checkpoint": torch_callable(load_generator(load_checkpoint(checkpoint)))}


def evaluate_rig(data: EvalData, gens: dict[str, GeneratorFn], samples: int = SAMPLES, seed: int = 0,
                 anchor_apex: bool = True, compare_unanchored: bool = True, drift_detail: bool = True) -> dict:
    """All metrics of one rig for each generator path; returns the result record (with per-frame curves).

    ``drift_detail``: also play every transition of the long sequences alone (:mod:`training.gan.drift`).
    """
    t0 = time.perf_counter()
    labels, protos, scale = data.train.labels, data.train.prototypes, data.train.neutral_scale_mm
    L = len(labels)
    ref = data.reference
    test_disp, train_disp = displacements(data.test), displacements(data.train)
    rf = metrics.fit_classifier(train_disp, metrics.pair_classes(data.train.start, data.train.end, L), seed,
                                trees=20 if samples < SAMPLES else 200)
    real_acc = float(np.mean(rf.predict(metrics.track_features(test_disp))
                             == metrics.pair_classes(data.test.start, data.test.end, L)))
    pairs = eval_pairs(L, seed=seed)
    base = pair_baselines(data, pairs, scale)
    real = None if base["specificity_real_curve"] is None else np.asarray(base["specificity_real_curve"])
    paths = {}
    for name, gen in gens.items():
        t1 = time.perf_counter()
        spec_curves, accs, div = [], [], []
        for i, (a, b) in enumerate(pairs):
            gen_disp = pair_tracks(gen, ref, labels, protos, a, b, seed * 100000 + i, samples) - ref
            accs.append(float(np.mean(rf.predict(metrics.track_features(gen_disp)) == a * L + b)))
            div.append(metrics.mean_pairwise(gen_disp) * scale)
            held = test_disp[(data.test.start == a) & (data.test.end == b)]
            if len(held):
                spec_curves.append(metrics.nearest_curves(gen_disp, held).mean(axis=0) * scale)
        comp = composed_error(gen, data.composed, labels, protos, seed * 100000 + 5000, samples, scale, anchor_apex)
        spec = np.mean(spec_curves, axis=0)
        paths[name] = {
            "classification_mean": float(np.mean(accs)), "specificity_mean_mm": float(spec.mean()),
            "composed_error_by_transition_mm": by_transition(comp),
            "diversity_mm": float(np.nanmean(div)), "curves": {"specificity": spec.tolist(), "composed": comp.tolist()},
            "wall_s": time.perf_counter() - t1}
        if data.composed_long:
            long = composed_error(gen, data.composed_long, labels, protos, seed * 100000 + 7000, samples, scale,
                                  anchor_apex)
            paths[name]["composed_long_error_by_transition_mm"] = by_transition(long)
            paths[name]["curves"]["composed_long"] = long.tolist()
            if drift_detail:  # each transition alone from its ground-truth start, same noise (training.gan.drift)
                alone = standalone_error(gen, data.composed_long, labels, protos, seed * 100000 + 7000, samples, scale,
                                         anchor_apex)
                paths[name]["composed_long_alone_error_by_transition_mm"] = by_transition(alone)
                paths[name]["curves"]["composed_long_alone"] = alone.tolist()
        if anchor_apex and compare_unanchored:  # the same samples composed as before the apex anchor (drift)
            free = {key: composed_error(gen, cs, labels, protos, seed * 100000 + off, samples, scale, False)
                    for key, cs, off in (("composed", data.composed, 5000), ("composed_long", data.composed_long, 7000))
                    if cs}
            paths[name]["without_apex_anchor"] = {f"{k}_error_by_transition_mm": by_transition(v) for k, v in free.items()}
            paths[name]["curves"].update({f"{k}_without_apex_anchor": v.tolist() for k, v in free.items()})
    return {
        "paths": paths, "classification_real_test": real_acc,
        "specificity_real_mm": float(real.mean()) if real is not None else float("nan"), **base,
        "anchor_apex": anchor_apex, "pairs": len(pairs), "samples_per_pair": samples,
        "train_transitions": len(data.train), "test_transitions": len(data.test), "data_source": data.source,
        "eval_wall_s": time.perf_counter() - t0,
    }


def checkpoint_info(checkpoint: Path) -> dict:
    """What the report says about a training run (and the run it was fine-tuned from, ``init``)."""
    ck = load_checkpoint(checkpoint)
    keys = ("lr", "batch", "n_critic", "gp_weight", "alpha_adv", "alpha_rec", "alpha_div", "rec_samples", "alpha_cls", "init")
    info = {"train_command": ck.get("train_command"), "train_iterations": ck.get("iteration"),
            "train_config": {k: ck["config"][k] for k in keys if k in ck["config"]},
            "train_cpu_wall_s": ck.get("wall_time_s")}
    init = ck["config"].get("init")
    if init and Path(init).is_file():
        base = load_checkpoint(init)
        info["init"] = {"checkpoint": init, "iterations": base.get("iteration"), "cpu_wall_s": base.get("wall_time_s")}
    return info


def plot(rec: dict, rig: str, img_dir: Path) -> list[Path]:
    """Fig. 6 (specificity per frame) and Fig. 7 (composed error per frame) of one rig, each generator path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img_dir.mkdir(parents=True, exist_ok=True)
    out = []
    styles = dict(zip(rec["paths"], ("-", ":")))
    fig, ax = plt.subplots(figsize=(5, 3.2), dpi=100)
    for name, p in rec["paths"].items():
        ax.plot(p["curves"]["specificity"], styles[name], label=f"generated -> nearest held-out ({PATH_NAMES[name]})")
    if rec["specificity_real_curve"]:
        ax.plot(rec["specificity_real_curve"], "--", label="held-out -> nearest other real")
    ax.set(xlabel="frame", ylabel="mean landmark distance (mm)", title=f"Specificity ({rig})")
    ax.legend(fontsize=7)
    fig.tight_layout()
    out.append(img_dir / f"gan_specificity_{rig}.png")
    fig.savefig(out[-1])
    plt.close(fig)
    curves = [k for k in ("composed", "composed_long") if k in next(iter(rec["paths"].values()))["curves"]]
    fig, axes = plt.subplots(1, len(curves), figsize=(5 * len(curves), 3.2), dpi=100, squeeze=False)
    for ax, key in zip(axes[0], curves):
        for name, p in rec["paths"].items():
            comp = p["curves"][key]
            ax.plot(comp, styles[name], label=PATH_NAMES[name])
        first = next(iter(rec["paths"].values()))["curves"]
        if f"{key}_alone" in first:  # each transition alone from its ground-truth start (training.gan.drift)
            ax.plot(first[f"{key}_alone"], "-.", color="tab:green", lw=0.9,
                    label=f"{PATH_NAMES[next(iter(rec['paths']))]}, each transition alone")
        if f"{key}_without_apex_anchor" in first:
            ax.plot(first[f"{key}_without_apex_anchor"], "--", color="grey",
                    label=f"{PATH_NAMES[next(iter(rec['paths']))]}, without the apex anchor")
        k = (len(comp) - 1) // 29
        for t in range(1, k):
            ax.axvline(29 * t, color="grey", lw=0.8, ls=":")
        ax.set(xlabel="frame", ylabel="error vs ground truth (mm)", ylim=(0, None),
               title=f"Composed sequences, {k} transitions ({rig})")
        ax.legend(fontsize=7)
    fig.tight_layout()
    out.append(img_dir / f"gan_composed_{rig}.png")
    fig.savefig(out[-1])
    plt.close(fig)
    return out


def goals(rec: dict, path: str = "onnx_runtime") -> dict:
    """The issue's goal numbers of one rig, on the runtime path: ratios to the real data, last/first composed error."""
    m = rec["paths"][path]
    out = {"diversity_ratio": m["diversity_mm"] / rec["diversity_real_mm"],
           "specificity_ratio": m["specificity_mean_mm"] / rec["specificity_real_mm"],
           "classification_mean": m["classification_mean"]}
    for key, name in (("composed_error_by_transition_mm", "composed_ratio_3"),
                      ("composed_long_error_by_transition_mm", "composed_ratio_10")):
        if key in m:
            out[name] = m[key][-1] / m[key][0]
    replay = rec.get("specificity_training_replay_mm")
    if replay is not None:  # a perfect generator (training transitions replayed), scored like the samples
        out["specificity_training_replay_mm"] = replay
        out["specificity_training_replay_ratio"] = replay / rec["specificity_real_mm"]
        out["specificity_ratio_vs_training_replay"] = m["specificity_mean_mm"] / replay
        out["specificity_frame0_floor_mm"] = rec["specificity_frame0_floor_mm"]
    if "composed_long_error_by_transition_mm" in m:  # both transitions start on a generated end (the first on truth)
        long = m["composed_long_error_by_transition_mm"]
        out["composed_ratio_10_last_to_second"] = long[-1] / long[1]
        st = drift_stats(long, m.get("composed_long_alone_error_by_transition_mm"))
        out["composed_ratio_10_last3_to_first3"] = st["last3_to_first3"]
        out["composed_slope_10"] = st["slope_per_transition"]  # fraction of the mean error per transition
        if "ratio_vs_alone" in st:  # each transition's label pair divided out (training.gan.drift)
            out["composed_ratio_10_vs_alone"] = st["ratio_vs_alone"]
            out["composed_to_alone_10_last_to_second"] = st["last_to_second_vs_alone"]
            out["composed_to_alone_slope_10"] = st["composed_to_alone_slope_after_first"]
    return out


def run(rigs: list[str], quick: bool, runs: Path, iters: int, md: Path, json_path: Path, img_dir: Path,
        command: str, seed: int = 0, lr: float = 5e-4, batch: int = 64, anchor_apex: bool = True) -> dict:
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
        onnx_path = export_generator_checkpoint(ckpt, runs / rig / "generator.onnx")  # what a user would ship
        rec = evaluate_rig(data, generators(ckpt, onnx_path), samples=8 if quick else SAMPLES, seed=seed,
                           anchor_apex=anchor_apex)
        rec["goals"] = goals(rec)
        rec.update(checkpoint_info(ckpt), onnx=str(onnx_path))
        rec["data_wall_s"] = time.perf_counter() - t0 - rec["eval_wall_s"]
        rec["images"] = [str(p.relative_to(img_dir.parent.parent)) if p.is_relative_to(img_dir.parent.parent)
                         else str(p) for p in plot(rec, rig, img_dir)]
        rec["evaluate_command"], rec["checkpoint"] = command, str(ckpt)
        results[rig] = rec
    json_path.parent.mkdir(parents=True, exist_ok=True)
    detail = json_path.with_name(json_path.stem + "_detail.json")
    if not quick and detail.is_file():  # rigs not evaluated this time keep their earlier records
        earlier = json.loads(detail.read_text())
        results = {**{r: v for r, v in earlier.items() if r not in results and "goals" in v}, **results}
    write_json(results, json_path)
    render_docs(results, md, json_path, command, quick)
    return results


def write_json(results: dict, json_path: Path) -> None:
    """The summary JSON (per rig the goal numbers of :func:`goals`, recomputed from the measured lists, then the
    real baselines and each path's metrics) and the detail JSON beside it (``<stem>_detail.json``)."""
    keys = ("classification_mean", "specificity_mean_mm", "composed_error_by_transition_mm",
            "composed_long_error_by_transition_mm", "composed_long_alone_error_by_transition_mm", "diversity_mm")
    real = ("classification_real_test", "specificity_real_mm", "diversity_real_mm")
    for v in results.values():
        if "paths" in v:
            v["goals"] = goals(v)
    json_path.write_text(json.dumps({r: ({**v["goals"], **{k: v[k] for k in real},
                                          **{p: {k: m[k] for k in keys if k in m} for p, m in v["paths"].items()},
                                          "checkpoint": v.get("checkpoint"), "anchor_apex": v.get("anchor_apex")})
                                     if "skipped" not in v else v for r, v in results.items()}, indent=2) + "\n")
    json_path.with_name(json_path.stem + "_detail.json").write_text(json.dumps(results, indent=1) + "\n")


def render_docs(results: dict, md: Path, json_path: Path, command: str, quick: bool = False) -> None:
    """``md`` from the results, with the sweeps, the earlier generators' goals, the diagnosis evaluation and a
    candidate where their JSON files exist beside ``json_path``."""
    extra = {}
    for key, name in (("sweep", "gan_sweep.json"), ("before", "gan_before.json"), ("previous", "gan_v8.json"),
                      ("diagnosis", "gan_diagnosis_detail.json"), ("candidate", "gan_candidate_detail.json"),
                      ("ceilings", "gan_ceilings.json")):
        f = json_path.with_name(name)
        if f.is_file() and not quick and f != json_path and f != json_path.with_name(json_path.stem + "_detail.json"):
            extra[key] = json.loads(f.read_text())
            if key in ("diagnosis", "candidate", "ceilings"):
                extra[key]["_json"] = f"docs/results/{name.replace('_detail', '')}"
    if not quick:
        extra["sweeps_v3"] = {f"docs/results/{f.name}": json.loads(f.read_text())
                              for f in sorted(json_path.parent.glob("gan_sweep_v[0-9]*_*.json"))}
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(render(results, command, quick, **extra))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.gan.evaluate", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="synthetic data and a tiny run (< 60 s)")
    ap.add_argument("--rigs", default="ours,ict")
    ap.add_argument("--runs", type=Path, default=None, help="training runs / data cache (default <cache>/gan)")
    ap.add_argument("--iters", type=int, default=None, help="training iterations where a rig has no final.pt "
                    "(default 2200, what the documented runs reached)")
    ap.add_argument("--lr", type=float, default=5e-4, help="learning rate of such a training run")
    ap.add_argument("--batch", type=int, default=64, help="batch of such a training run")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-anchor-apex", action="store_true",
                    help="compose without the apex anchor (the composition before issue 14); by default both are "
                         "measured and the anchored one is the result")
    ap.add_argument("--md", type=Path, default=REPO / "docs" / "gan.md")
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "gan.json")
    ap.add_argument("--img-dir", type=Path, default=REPO / "docs" / "img")
    ap.add_argument("--render-only", action="store_true",
                    help="only re-render --md from the JSON files of earlier evaluations (nothing is measured)")
    ap.add_argument("--regoal", action="store_true",
                    help="recompute the goal numbers of --json from its detail file (nothing is measured), then render")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    if args.render_only or args.regoal:
        detail = args.json.with_name(args.json.stem + "_detail.json")
        if args.regoal:
            write_json(json.loads(detail.read_text()), args.json)
        render_docs(json.loads(detail.read_text()), args.md, args.json, "python -m training.gan.evaluate (per rig below)")
        return
    rigs = ["synthetic"] if args.quick else [r for r in args.rigs.split(",") if r]
    runs = args.runs or (cache_root() / ("quick" if args.quick else ""))
    iters = args.iters if args.iters is not None else (15 if args.quick else 2200)
    command = "python -m training.gan.evaluate " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    res = run(rigs, args.quick, runs, iters, args.md, args.json, args.img_dir, command, args.seed, args.lr, args.batch,
              anchor_apex=not args.no_anchor_apex)
    for rig, rec in res.items():
        if "skipped" in rec:
            print(f"{rig}: skipped ({rec['skipped']})")
        else:
            for name, m in rec["paths"].items():
                print(f"{rig} [{PATH_NAMES[name]}]: composed (10) "
                      f"{np.round(m.get('composed_long_error_by_transition_mm', []), 2)} mm; accuracy {m['classification_mean']:.3f}, specificity "
                      f"{m['specificity_mean_mm']:.2f} mm (real {rec['specificity_real_mm']:.2f}), composed "
                      f"{np.round(m['composed_error_by_transition_mm'], 2)} mm, diversity {m['diversity_mm']:.2f} mm "
                      f"(real {rec['diversity_real_mm']:.2f})")

if __name__ == "__main__":
    main()
