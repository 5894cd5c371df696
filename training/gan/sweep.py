"""Short fine-tuning runs that vary one thing of Motion3DGAN's loss, scored like the evaluation (diagnosis).

``python -m training.gan.sweep --rig ours --base <cache>/gan/ours/final.pt --iters 120``

Each variant starts from the same ``--base`` checkpoint (trained on the rig's training subjects), trains
``--iters`` more iterations with one setting changed (``alpha_rec``: the L1 reconstruction weight that pulls
samples to the pair's mean; ``alpha_div``: a mode-seeking term that makes the generator use its noise;
``rec_samples``: the L1 against the nearest of several samples instead of one;
the control continues unchanged: training length), then is scored through the runtime composition on the
held-out subjects (:func:`training.gan.evaluate.evaluate_rig`, torch path, fewer samples). The base itself
is scored too (composed errors without the apex anchor, ``anchor_apex=False``). Writes ``docs/results/gan_sweep.json`` (numbers from this script only).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from .evaldata import rig_data
from .evaluate import REPO, cache_root, evaluate_rig
from .generate import torch_callable
from .train import TrainConfig, load_checkpoint, load_generator, train

VARIANTS = {
    "control": {},
    "rec1": {"alpha_rec": 1.0},
    "rec0": {"alpha_rec": 0.0},
    "ms1": {"alpha_div": 1.0},
    "nearest4": {"rec_samples": 4},
    "nearest8": {"rec_samples": 8},
}


def score(data, checkpoint: Path, samples: int) -> dict:
    # composed without the apex anchor: the training variants compared on the composition they were first scored on
    rec = evaluate_rig(data, {"torch": torch_callable(load_generator(load_checkpoint(checkpoint)))}, samples=samples,
                       anchor_apex=False, compare_unanchored=False)
    m = rec["paths"]["torch"]
    return {"diversity_ratio": m["diversity_mm"] / rec["diversity_real_mm"],
            "specificity_ratio": m["specificity_mean_mm"] / rec["specificity_real_mm"],
            "classification_mean": m["classification_mean"],
            "composed_error_by_transition_mm": m["composed_error_by_transition_mm"],
            "diversity_mm": m["diversity_mm"], "specificity_mean_mm": m["specificity_mean_mm"]}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.gan.sweep", description=__doc__.splitlines()[0])
    ap.add_argument("--rig", default="ours")
    ap.add_argument("--base", type=Path, required=True, help="checkpoint every variant starts from")
    ap.add_argument("--iters", type=int, default=120)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--samples", type=int, default=32)
    ap.add_argument("--out", type=Path, default=None, help="run folders (default <cache>/gan-sweep/<rig>)")
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "gan_sweep.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    out = args.out or (cache_root().parent / "gan-sweep" / args.rig)
    data = rig_data(args.rig, cache_root() / args.rig)
    base = load_checkpoint(args.base)["config"]
    results = {"rig": args.rig, "base": str(args.base), "iters": args.iters, "samples": args.samples,
               "base_config": base, "runs": {}}
    if args.json.is_file():  # add to an earlier sweep of the same base (same settings)
        old = json.loads(args.json.read_text())
        if all(old.get(k) == results[k] for k in ("rig", "base", "iters", "samples")):
            results = old
    t0 = time.perf_counter() - results.get("wall_s", 0.0)
    if "base" not in results["runs"]:
        results["runs"]["base"] = {"changed": {}, "train_wall_s": 0.0, **score(data, args.base, args.samples)}
        print("base", results["runs"]["base"], flush=True)
    for name in args.variants.split(","):
        change = VARIANTS[name]
        cfg = TrainConfig(iters=args.iters, batch=base["batch"], lr=base["lr"], seed=1,
                          alpha_rec=base["alpha_rec"], ckpt_every=10**9, init=str(args.base))
        for k, v in change.items():
            setattr(cfg, k, v)
        t1 = time.perf_counter()
        ck = train(data.train, out / name, cfg, command=f"training.gan.sweep {name}", progress=False)
        results["runs"][name] = {"changed": change, "train_wall_s": round(time.perf_counter() - t1, 1),
                                 **score(data, ck, args.samples)}
        print(name, results["runs"][name], flush=True)
        results["wall_s"] = round(time.perf_counter() - t0, 1)
        args.json.write_text(json.dumps(results, indent=1) + "\n")


if __name__ == "__main__":
    main()
