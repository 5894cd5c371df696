"""Short fine-tuning runs that vary one thing of Motion3DGAN's loss, scored like the evaluation (diagnosis).

``python -m training.gan.sweep --rig ours --base <cache>/gan/ours/final.pt --iters 120``

Each variant starts from the same ``--base`` checkpoint (trained on the rig's training subjects), trains
``--iters`` more iterations with one setting changed (``alpha_rec``: the L1 reconstruction weight that pulls
samples to the pair's mean; ``alpha_div``: a mode-seeking term that makes the generator use its noise;
``rec_samples``: the L1 against the nearest of several samples instead of one; ``alpha_cls``: an auxiliary
label classifier's cross-entropy, so that diverse samples still read as their pair;
the control continues unchanged: training length), then is scored through the runtime composition on the
held-out subjects (:func:`training.gan.evaluate.evaluate_rig`, torch path, fewer samples). The base itself
is scored too (composed errors without the apex anchor, ``anchor_apex=False``). Writes ``docs/results/gan_sweep.json`` (numbers from this script only).
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import torch

from .evaldata import rig_data
from .evaluate import REPO, cache_root, evaluate_rig, goals
from .generate import torch_callable
from .train import TrainConfig, load_checkpoint, load_generator, train

VARIANTS = {
    "control": {},
    "rec1": {"alpha_rec": 1.0},
    "rec0": {"alpha_rec": 0.0},
    "ms1": {"alpha_div": 1.0},
    "nearest4": {"rec_samples": 4},
    "nearest8": {"rec_samples": 8},
    # issue 14, v3: between the paper's loss (rec_samples 1) and the v2 runs (rec_samples 8, 1000 iterations)
    "nearest2": {"rec_samples": 2},
    "nearest8_rec20": {"rec_samples": 8, "alpha_rec": 20.0},  # nearest8 with the L1 weight doubled
    # issue 14, v4: the auxiliary label classifier's cross-entropy (training.gan.aux_classifier) on top
    "nearest8_cls1": {"rec_samples": 8, "alpha_cls": 1.0},
    "nearest8_cls3": {"rec_samples": 8, "alpha_cls": 3.0},
    "nearest8_rec20_cls1": {"rec_samples": 8, "alpha_rec": 20.0, "alpha_cls": 1.0},
    # issue 14, v5: the amplitude head sees the motion features (an end off its apex is an amplitude off its motion)
    "nearest8_amp": {"rec_samples": 8, "amp_from_motion": True},
    "nearest8_rec20_amp": {"rec_samples": 8, "alpha_rec": 20.0, "amp_from_motion": True},
    "nearest4_amp": {"rec_samples": 4, "amp_from_motion": True},
    # v6: the critic sees the end move, so ends off the label's apex are judged directly
    "nearest8_end": {"rec_samples": 8, "critic_sees_end": True},
    "nearest8_end_amp": {"rec_samples": 8, "critic_sees_end": True, "amp_from_motion": True},
    # v7 (from the v2 runs): the same loss at a fifth of the learning rate, longer (training length)
    "nearest8_slow": {"rec_samples": 8, "lr": 1e-4},
    # v8 (from nearest8_slow@1000): a fifth of that again (annealing)
    "nearest8_anneal": {"rec_samples": 8, "lr": 2e-5},
    # v9 (from v8@1000, ict): the L1 to the nearest of 4 samples (fidelity over spread) at the annealed rate
    "nearest4_anneal": {"rec_samples": 4, "lr": 2e-5},
}


def score(data, checkpoint: Path, samples: int, anchor_apex: bool = False) -> dict:
    """The goal numbers of one checkpoint (torch path, ``samples`` per pair, a 20-tree classifier).

    ``anchor_apex`` False: the composition the first sweep was scored on (``docs/results/gan_sweep.json``);
    True: the runtime's (``FaceMotion.generate``), as the goals are stated.
    """
    t0 = time.perf_counter()
    rec = evaluate_rig(data, {"torch": torch_callable(load_generator(load_checkpoint(checkpoint)))}, samples=samples,
                       anchor_apex=anchor_apex, compare_unanchored=False)
    m = rec["paths"]["torch"]
    out = {**goals(rec, "torch"),
           "composed_error_by_transition_mm": m["composed_error_by_transition_mm"],
           "diversity_mm": m["diversity_mm"], "specificity_mean_mm": m["specificity_mean_mm"]}
    if "composed_long_error_by_transition_mm" in m:
        out["composed_long_error_by_transition_mm"] = m["composed_long_error_by_transition_mm"]
    return {**out, "score_wall_s": round(time.perf_counter() - t0, 1)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.gan.sweep", description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="ours")
    ap.add_argument("--base", type=Path, required=True, help="checkpoint every variant starts from")
    ap.add_argument("--iters", type=int, default=120)
    ap.add_argument("--ladder", default=None,
                    help="score each variant after each of these iteration counts (e.g. 150,300: one run, resumed); "
                         "default: --iters only")
    ap.add_argument("--variants", default="control,rec1,rec0,ms1,nearest4,nearest8")
    ap.add_argument("--reference", action="append", default=[], metavar="NAME=CKPT",
                    help="also score this checkpoint as is (e.g. v2=<cache>/gan-v2/ours/final.pt)")
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--anchor-apex", action="store_true",
                    help="compose with the runtime's apex anchor (the goals' composition); default off, as the first sweep")
    ap.add_argument("--out", type=Path, default=None, help="run folders (default <cache>/gan-sweep/<rig>)")
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "gan_sweep.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = args.out or (cache_root().parent / "gan-sweep" / args.rig)
    data = rig_data(args.rig, cache_root() / args.rig)
    base = load_checkpoint(args.base)["config"]
    ladder = [int(x) for x in args.ladder.split(",")] if args.ladder else [args.iters]
    results = {"rig": args.rig, "base": str(args.base), "iters": ladder[-1] if args.ladder else args.iters,
               "samples": args.samples, "base_config": base, "runs": {}}
    if args.ladder:
        results["ladder"] = ladder
    if args.anchor_apex:
        results["anchor_apex"] = True
    same = ("rig", "base", "iters", "samples", "ladder", "anchor_apex")
    if args.json.is_file():  # add to an earlier sweep of the same base (same settings)
        old = json.loads(args.json.read_text())
        if all(old.get(k) == results.get(k) for k in same):
            results = old
    t0 = time.perf_counter() - results.get("wall_s", 0.0)
    results["command"] = "python -m training.gan.sweep " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))

    def write() -> None:
        results["wall_s"] = round(time.perf_counter() - t0, 1)
        args.json.write_text(json.dumps(results, indent=1) + "\n")

    refs = [("base", str(args.base))] + [tuple(r.split("=", 1)) for r in args.reference]
    write()
    for name, ck in refs:
        if name not in results["runs"]:
            results["runs"][name] = {"changed": {}, "checkpoint": ck, "train_wall_s": 0.0,
                                     **score(data, Path(ck), args.samples, args.anchor_apex)}
            print(name, results["runs"][name], flush=True)
            write()
    for name in [v for v in args.variants.split(",") if v]:
        change = VARIANTS[name]
        if all((f"{name}@{n}" if args.ladder else name) in results["runs"] for n in ladder):
            continue  # measured by an earlier call with the same settings
        cfg = TrainConfig(iters=ladder[0], batch=base["batch"], lr=base["lr"], seed=1,
                          alpha_rec=base["alpha_rec"], ckpt_every=10**9, init=str(args.base))
        for k, v in change.items():
            setattr(cfg.model if hasattr(cfg.model, k) else cfg, k, v)
        wall = 0.0
        for i, iters in enumerate(ladder):
            key = f"{name}@{iters}" if args.ladder else name
            cfg.iters = iters
            t1 = time.perf_counter()
            ck = train(data.train, out / name, cfg, resume=i > 0, command=f"training.gan.sweep {name}", progress=False)
            wall += time.perf_counter() - t1
            if args.ladder:  # keep each rung's generator (final.pt is the next rung's start)
                ck = Path(shutil.copy(ck, ck.with_name(f"final_{iters}.pt")))
            results["runs"][key] = {"changed": change, "iterations": iters, "checkpoint": str(ck),
                                    "train_wall_s": round(wall, 1), **score(data, ck, args.samples, args.anchor_apex)}
            print(key, results["runs"][key], flush=True)
            write()


if __name__ == "__main__":
    main()
