"""What limits diversity and accuracy together: ceilings and trade-offs of the Motion3DGAN goals (issue 14).

``python -m training.gan.ceilings [--rigs ours,ict] [--generator RIG=CKPT ...]`` -> ``docs/results/gan_ceilings.json``

Three measurements per rig, all with the evaluation's 200-tree classifier, pairs and real diversity
(:mod:`training.gan.evaluate`, :mod:`training.gan.baselines`):

* **Perfect generator** (no network): the held-out transitions (classification) and all real transitions
  (diversity) replayed the way the runtime plays a generated motion: from the start label's prototype.
  A generated motion ``a -> b`` is the move ``x_T - x_0`` of a real one; played from ``P_a`` it ends at
  ``P_a + x_T - x_0``, which carries the subject's offset from ``P_a`` into the end. ``beta`` in [0, 1]
  keeps that share of the start offset at the end (``x + ((1 - t) + beta t) (P_a - x_0)``): ``beta = 1``
  is the runtime's convention, ``beta = 0`` a generator whose ends keep each subject's own apex. The
  largest classification / diversity a generator can score under each convention.
* **Perfect generator, composed** (``perfect_generator_composed``): real training motions of each pair
  (:func:`replay_generator`) composed by the runtime into the evaluation's 3- and 10-transition
  sequences and scored as the drift goal scores a generator (``composed_ratio_3``, ``composed_ratio_10``).
* **Truncation** (``psi``): a trained generator with its noise scaled by ``psi`` (BigGAN's trick).
* **End clipping** (``q``): the same generator with each transition's end pulled into the ``q``-quantile
  ball of the real ends of its end label (played from the prototype), spread linearly over the transition.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime.compose import GeneratorFn

from . import metrics
from .baselines import pair_baselines
from .drift import drift_stats, standalone_error
from .evaldata import EvalData, displacements, rig_data
from .evaluate import REPO, by_transition, cache_root, composed_error, eval_pairs, pair_tracks
from .generate import torch_callable
from .train import load_checkpoint, load_generator

BETAS = (0.0, 0.25, 0.5, 0.75, 1.0)
PSIS = (1.0, 0.9, 0.8, 0.7, 0.6, 0.4)
QUANTILES = (1.0, 0.95, 0.9, 0.75)
SAMPLES = 64


def _ramp(frames: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, frames)[:, None, None]


def from_prototype(disp: np.ndarray, start: np.ndarray, protos: np.ndarray, beta: float) -> np.ndarray:
    """Real displacement tracks ``(M, T, 68, 3)`` moved to start on their start label's prototype.

    The start offset ``P_a - x_0`` is added in full at frame 0 and in the share ``beta`` at the last frame.
    """
    t = _ramp(disp.shape[1])
    return disp + ((1 - t) + beta * t) * (protos[start] - disp[:, 0])[:, None]


def perfect_generator(data: EvalData, rf, pairs: list[tuple[int, int]], real_div: float,
                      betas: tuple[float, ...] = BETAS) -> dict:
    """Classification and diversity ratio of the real transitions replayed from the prototype, per ``beta``."""
    L, protos, scale = len(data.train.labels), data.train.prototypes, data.train.neutral_scale_mm
    test, train = displacements(data.test), displacements(data.train)
    alld = np.concatenate([train, test])
    alls, alle = np.concatenate([data.train.start, data.test.start]), np.concatenate([data.train.end, data.test.end])
    out = {}
    for beta in betas:
        moved = from_prototype(test, data.test.start, protos, beta)
        acc = float(np.mean(rf.predict(metrics.track_features(moved)) == data.test.start * L + data.test.end))
        every = from_prototype(alld, alls, protos, beta)
        div = float(np.nanmean([metrics.mean_pairwise(every[(alls == a) & (alle == b)]) * scale for a, b in pairs]))
        out[str(beta)] = {"classification": acc, "diversity_ratio": div / real_div}
    return out


def replay_generator(train) -> GeneratorFn:
    """A generator callable (runtime contract) that returns real training motions: for each row, one of the
    training transitions of its ``(start, end)`` pair (unit SRVF and amplitude), picked by the row's noise.

    Composed by the runtime (:func:`facemotion_runtime.compose.compose`), it is the perfect generator of the
    drift check: whatever its composed error does over a sequence, a generator that reproduces the training
    distribution exactly does too."""
    L = len(train.labels)
    pair = np.asarray(train.start) * L + np.asarray(train.end)
    order = np.argsort(pair, kind="stable")
    first = np.searchsorted(pair[order], np.arange(L * L))
    count = np.searchsorted(pair[order], np.arange(L * L), side="right") - first
    unit, amp = np.asarray(train.unit, np.float32), np.asarray(train.amplitude, np.float32)

    def gen(z: np.ndarray, s: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.asarray(s, np.int64) * L + np.asarray(e, np.int64)
        if np.any(count[k] == 0):
            raise ValueError("a label pair without training transitions cannot be replayed")
        pick = (np.abs(np.asarray(z, np.float64)[:, 0]) * 1e6).astype(np.int64) % count[k]
        rows = order[first[k] + pick]
        return unit[rows], amp[rows]

    return gen


def composed_ceiling(data: EvalData, samples: int = SAMPLES, seed: int = 0) -> dict:
    """The drift numbers of :mod:`training.gan.evaluate` (``composed_ratio_3``, ``composed_ratio_10`` and the
    composed-vs-alone statistics of :mod:`training.gan.drift`) for :func:`replay_generator`, same sequences,
    seeds and runtime composition as the evaluation."""
    labels, protos, scale = data.train.labels, data.train.prototypes, data.train.neutral_scale_mm
    gen = replay_generator(data.train)
    out = {}
    for key, seqs, off in (("3", data.composed, 5000), ("10", data.composed_long, 7000)):
        if not seqs:
            continue
        comp = by_transition(composed_error(gen, seqs, labels, protos, seed * 100000 + off, samples, scale))
        alone = by_transition(standalone_error(gen, seqs, labels, protos, seed * 100000 + off, samples, scale, True))
        out[f"composed_ratio_{key}"] = comp[-1] / comp[0]
        out[f"composed_error_by_transition_{key}_mm"] = comp
        out[f"alone_error_by_transition_{key}_mm"] = alone
        out[f"drift_{key}"] = drift_stats(comp, alone)
    return out


def clip_ends(tracks: np.ndarray, target: np.ndarray, radius: float) -> np.ndarray:
    """Tracks ``(n, T, 68, 3)`` whose end offset from ``target`` (68, 3) beyond ``radius`` (Frobenius) is removed linearly."""
    e = tracks[:, -1] - target
    n = np.linalg.norm(e.reshape(len(e), -1), axis=1)
    keep = np.minimum(1.0, radius / np.maximum(n, 1e-12))
    return tracks + _ramp(tracks.shape[1]) * ((keep - 1)[:, None, None] * e)[:, None]


def generator_tradeoffs(data: EvalData, rf, pairs: list[tuple[int, int]], real_div: float, checkpoint: Path,
                        psis: tuple[float, ...] = PSIS, quantiles: tuple[float, ...] = QUANTILES,
                        samples: int = SAMPLES) -> dict:
    """Classification and diversity ratio of a trained generator under truncation and under end clipping."""
    labels, protos, scale = data.train.labels, data.train.prototypes, data.train.neutral_scale_mm
    L, ref = len(labels), data.reference
    base = torch_callable(load_generator(load_checkpoint(checkpoint)))
    train = displacements(data.train)
    ends = protos[data.train.start] + train[:, -1] - train[:, 0]  # real ends played from the prototype
    end_off = np.linalg.norm((ends - protos[data.train.end]).reshape(len(train), -1), axis=1)

    def score(tracks: dict) -> dict:
        acc = [np.mean(rf.predict(metrics.track_features(g)) == a * L + b) for (a, b), g in tracks.items()]
        div = [metrics.mean_pairwise(g) * scale for g in tracks.values()]
        return {"classification": float(np.mean(acc)), "diversity_ratio": float(np.nanmean(div)) / real_div}

    trunc, plain = {}, None
    for psi in psis:
        def gen(z, s, e, psi=psi):
            return base(np.float32(psi) * z, s, e)

        tracks = {(a, b): pair_tracks(gen, ref, labels, protos, a, b, i, samples) - ref for i, (a, b) in enumerate(pairs)}
        trunc[str(psi)] = score(tracks)
        plain = tracks if psi == 1.0 else plain
    clipped = {}
    for q in quantiles:
        radius = {b: float(np.quantile(end_off[data.train.end == b], q)) for b in {b for _, b in pairs}}
        clipped[str(q)] = score({(a, b): clip_ends(g, protos[b], radius[b]) for (a, b), g in plain.items()})
    return {"checkpoint": str(checkpoint), "truncation_psi": trunc, "end_clip_quantile": clipped}


def run_rig(rig: str, generator: Path | None) -> dict:
    t0 = time.perf_counter()
    data = rig_data(rig, cache_root() / rig, progress=False)
    L, scale = len(data.train.labels), data.train.neutral_scale_mm
    rf = metrics.fit_classifier(displacements(data.train), metrics.pair_classes(data.train.start, data.train.end, L),
                                0, trees=200)
    pairs = eval_pairs(L)
    real_div = pair_baselines(data, pairs, scale)["diversity_real_mm"]
    rec = {"diversity_real_mm": real_div, "perfect_generator_beta": perfect_generator(data, rf, pairs, real_div),
           "perfect_generator_composed": composed_ceiling(data)}
    if generator is not None:
        rec["generator"] = generator_tradeoffs(data, rf, pairs, real_div, generator)
    rec["wall_s"] = round(time.perf_counter() - t0, 1)
    return rec


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.gan.ceilings", description=__doc__.splitlines()[0])
    ap.add_argument("--rigs", default="ours,ict")
    ap.add_argument("--generator", action="append", default=[], metavar="RIG=CKPT",
                    help="a trained checkpoint whose truncation / end-clipping trade-offs to measure")
    ap.add_argument("--json", type=Path, default=REPO / "docs" / "results" / "gan_ceilings.json")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    gens = dict(g.split("=", 1) for g in args.generator)
    out = {"command": "python -m training.gan.ceilings " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:])),
           "machine": f"{platform.processor() or platform.machine()}, {platform.system()}", "rigs": {}}
    for rig in [r for r in args.rigs.split(",") if r]:
        out["rigs"][rig] = run_rig(rig, Path(gens[rig]) if rig in gens else None)
        print(rig, json.dumps(out["rigs"][rig]), flush=True)
    args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
