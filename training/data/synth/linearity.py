"""How far from linear are synthesised displacements? PCA-k reconstruction on held-out subjects.

A linear blendshape synthesiser gives every subject the same displacement for the same weights, so its
displacements lie in the span of the rig's shapes and a PCA fitted on a few subjects reconstructs any
other subject exactly. Deformation transfer makes the displacement depend on identity: PCA-k fitted on
training subjects then reconstructs held-out subjects worse than the training ones. This script measures
the relative reconstruction error ``||X - PCA_k(X)||_F / ||X||_F`` of dense displacements (mm, vertex
noise off) for k = 38, 220 (capped at the rank available), on train and held-out subjects, with and
without transfer, and writes ``docs/results/synth_linearity_<rig>.json``::

    python -m training.data.synth.linearity --rig ict [--train 12 --test 6 --frame-step 8]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..recipes import COMA_LABELS
from ..rig_files import repo_root
from .generate import synthesise
from .presets import get_rig


def displacements(data) -> np.ndarray:
    """(F, N*3) float32 displacements of every frame from its subject's neutral."""
    rows = [(t.vertices - data.neutrals[t.subject][None]).reshape(len(t.vertices), -1) for t in data.takes]
    return np.concatenate(rows).astype(np.float32)


def pca_errors(train: np.ndarray, test: np.ndarray, ks: list[int]) -> dict[int, tuple[float, float]]:
    """Relative Frobenius errors (train, test) of PCA-k fitted on ``train`` (centred), via the Gram matrix."""
    mean = train.mean(axis=0)
    a, b = train - mean, test - mean
    evals, evecs = np.linalg.eigh((a @ a.T).astype(np.float64))
    order = np.argsort(evals)[::-1]
    evals, evecs = evals[order], evecs[:, order]
    keep = evals > evals[0] * 1e-10
    basis = (evecs[:, keep].T @ a) / np.sqrt(evals[keep])[:, None]  # orthonormal rows (r, D)
    out = {}
    for k in ks:
        p = basis[: min(k, len(basis))].astype(np.float32)
        err = [float(np.linalg.norm(x - (x @ p.T) @ p) / np.linalg.norm(x + mean)) for x in (a, b)]
        out[k] = (err[0], err[1])
    return out


def measure(rig_name: str, n_train: int, n_test: int, frame_step: int, seed: int,
            ks: tuple[int, ...] = (38, 220)) -> dict:
    rig = get_rig(rig_name)
    labels = [lab for lab in COMA_LABELS if lab != "neutral"]
    result = {"rig": rig.name, "num_vertices": rig.num_vertices, "labels": labels, "train_subjects": n_train,
              "test_subjects": n_test, "frame_step": frame_step, "seed": seed, "vertex_noise_mm": 0.0,
              "metric": "||X - PCA_k(X)||_F / ||X||_F of dense displacements (mm), PCA fitted on train"}
    for transfer in (True, False):
        t0 = time.perf_counter()
        kw = dict(seed=seed, frame_step=frame_step, transfer=transfer, progress=False, noise_mm=0.0)
        train = displacements(synthesise(rig, list(range(n_train)), labels, **kw))
        test = displacements(synthesise(rig, list(range(n_train, n_train + n_test)), labels, **kw))
        errs = pca_errors(train, test, list(ks) + [len(train)])
        name = "transfer" if transfer else "linear"
        result[name] = {f"pca_{k if k < len(train) else 'max'}": {"k": min(k, len(train)), "train": e[0],
                                                                   "held_out": e[1]}
                        for k, e in errs.items()}
        result[name]["frames_train"], result[name]["frames_test"] = len(train), len(test)
        result[name]["seconds"] = round(time.perf_counter() - t0, 1)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="PCA-k linearity of synthesised displacements")
    ap.add_argument("--rig", default="ict")
    ap.add_argument("--train", type=int, default=12)
    ap.add_argument("--test", type=int, default=6)
    ap.add_argument("--frame-step", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="default docs/results/synth_linearity_<rig>.json")
    args = ap.parse_args(argv)
    args.out = args.out or repo_root() / "docs" / "results" / f"synth_linearity_{args.rig}.json"
    res = measure(args.rig, args.train, args.test, args.frame_step, args.seed)
    res["command"] = (f"python -m training.data.synth.linearity --rig {args.rig} --train {args.train} "
                      f"--test {args.test} --frame-step {args.frame_step} --seed {args.seed}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
