"""Why would S2D-Dec win? Linear data vs a hinged jaw, short vs long training, on the procedural rig.

Separates the two explanations of S2D-Dec's deficit (issue 14, goal 5) on one subject of rig ``ours``
(the procedural face, 5,094 vertices): random frames of the mouth/brow shapes plus jawOpen, the jaw posed

* ``linear``: as a blendshape (the rig's jawOpen delta scaled by the weight, like any linear rig), or
* ``hinge``: as the rig does it, a rotation of the skinned jaw about the hinge by ``weight * 0.25 rad``
  (a genuinely non-linear motion: the chin moves on an arc),

with jawOpen up to ``1`` (14 degrees) and up to ``2`` (29 degrees, ``-wide``), and

* ``corrective``: ``hinge-wide`` plus a combination shape (a 4 mm left-cheek bulge driven by
  jawOpen x mouthSmile_L) faded out within 12 mm of every landmark: a product of two weights that no
  linear function of the landmark displacements can produce.

On each, trained on the same
frames and scored on the same held-out frames (mean per-vertex error, mm; ``jaw_mm`` only on the jaw's
vertices, skin weight > 0.5; ``cheek_mm`` only where the corrective shape moves > 0.5 mm):

* ``linear map``: the best linear decoder (ridge regression 204 -> 3N, the ``linear`` kind's model class
  with an unrestricted basis), closed form;
* S2D-Dec (:func:`training.s2d.train.train_s2d`, cosine decay) at a short and a long epoch count.

The roughness of each decoder's fields against the truth's (:class:`facemotion_runtime.surface_smooth.
MeshLaplacian`) is reported too. Resumable: every result is written to the JSON as it lands, an
entry already there is kept, and a training that was stopped resumes from its ``last.pt`` (in
``$FACEMOTION_CACHE/s2d_nonlinear/``). Each run's validation curve (``val_mm`` per epoch, from its
``train.log``) goes into the JSON and the error-vs-epochs plot ``docs/img/s2d_nonlinear_epochs.png``
(:mod:`training.s2d.nonlinear_plot`). Under ``torchrun --nproc_per_node K`` every S2D-Dec training runs
with DistributedDataParallel (gloo, global batch 16) and only rank 0 writes::

    nice -n 10 python -m training.s2d.nonlinear [--frames 1400 --test 400 --epochs 8,32] \
        [--out docs/results/s2d_nonlinear.json] [--report]   # --report: only the docs/s2d.md block
    nice -n 19 torchrun --standalone --nproc_per_node 2 -m training.s2d.nonlinear --variants corrective --epochs 96
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.surface_smooth import MeshLaplacian

from training import distributed
from training.cache import cache_root
from training.data.rig_files import repo_root

SHAPES = ("mouthSmile_L", "mouthSmile_R", "mouthFunnel", "mouthPucker", "mouthStretch_L",
          "mouthRollLower", "browInnerUp_L", "eyeBlink_L")
VARIANTS = {"linear": ("linear", 1.0), "hinge": ("hinge", 1.0), "linear-wide": ("linear", 2.0),
            "hinge-wide": ("hinge", 2.0), "corrective": ("corrective", 2.0)}
CORRECTIVE_MM = 4.0  # peak of the cheek bulge at jawOpen = 2, mouthSmile_L = 1
LANDMARK_CLEARANCE_MM = 12.0
PLOT = "s2d_nonlinear_epochs.png"


def sample_weights(rig, frames: int, jaw_max: float, seed: int) -> np.ndarray:
    """(frames, S) weights: jawOpen ~ U(0, jaw_max), each of :data:`SHAPES` on with p 0.4 at U(0, 1)."""
    rng = np.random.default_rng(seed)
    w = np.zeros((frames, len(rig.shape_names)))
    w[:, rig.shape_index("jawOpen")] = rng.uniform(0, jaw_max, frames)
    for name in SHAPES:
        w[:, rig.shape_index(name)] = rng.uniform(0, 1, frames) * (rng.uniform(size=frames) < 0.4)
    return w


def corrective_shape(rig) -> np.ndarray:
    """(N, 3): a left-cheek bulge along the normals (cheekPuff_L's delta) faded out near every landmark,
    so the landmarks cannot see it directly."""
    from scipy.spatial import cKDTree

    delta = rig.shape_deltas[rig.shape_index("cheekPuff_L")]
    dist, _ = cKDTree(rig.neutral[np.asarray(rig.landmarks)]).query(rig.neutral)
    fade = np.clip((dist - LANDMARK_CLEARANCE_MM / 2) / (LANDMARK_CLEARANCE_MM / 2), 0, 1)
    out = delta * fade[:, None]
    return out * (CORRECTIVE_MM / max(float(np.linalg.norm(out, axis=-1).max()), 1e-9))


def pose(rig, weights: np.ndarray, jaw: str) -> np.ndarray:
    """Displacements (T, N, 3) float32: the rig's own posing (``hinge``), a plain linear blend (``linear``),
    or the hinge plus a corrective shape driven by jawOpen x mouthSmile_L (``corrective``: a combination
    shape, as production rigs have, invisible at the landmarks)."""
    if jaw == "linear":
        return np.tensordot(weights, rig.shape_deltas, axes=(-1, 0)).astype(np.float32)
    out = rig.expression_deltas(weights)
    if jaw == "corrective":
        both = weights[:, rig.shape_index("jawOpen")] / 2 * weights[:, rig.shape_index("mouthSmile_L")]
        out = out + both[:, None, None] * corrective_shape(rig)[None]
    return out.astype(np.float32)


def fit_linear_map(x: np.ndarray, y: np.ndarray, ridges=(1e-6, 1e-4, 1e-2)) -> tuple[np.ndarray, np.ndarray, float]:
    """(A (204, 3N), bias (3N,), ridge) of ``y ~ x A + bias``; ridge (relative to the mean eigenvalue)
    chosen on the last 15 % of the training frames, then refitted on all."""
    xf, yf = x.reshape(len(x), -1).astype(np.float64), y.reshape(len(y), -1).astype(np.float64)
    cut = int(0.85 * len(xf))

    def solve(a, b, r):
        mx, my = a.mean(0), b.mean(0)
        g = (a - mx).T @ (a - mx)
        m = np.linalg.solve(g + r * np.trace(g) / len(g) * np.eye(len(g)), (a - mx).T @ (b - my))
        return m, my - mx @ m

    errs = {}
    for r in ridges:
        m, c = solve(xf[:cut], yf[:cut], r)
        pred = (xf[cut:] @ m + c).reshape(-1, y.shape[1], 3)
        errs[r] = float(np.linalg.norm(pred - y[cut:], axis=-1).mean())
    best = min(errs, key=errs.get)
    m, c = solve(xf, yf, best)
    return m, c, best


def scores(pred: np.ndarray, true: np.ndarray, masks: dict, lap: MeshLaplacian) -> dict:
    err = np.linalg.norm(pred - true, axis=-1)
    moving = np.linalg.norm(true, axis=-1) > 0.1
    return {"mm": round(float(err.mean()), 4), **{k: round(float(err[:, m].mean()), 4) for k, m in masks.items()},
            "roughness_ratio": round(float(lap.roughness(pred, moving).mean() / lap.roughness(true, moving).mean()), 3)}


def read_log(log: Path) -> tuple[list[list[float]], float]:
    """([[epoch (1-based), val_mm], ...], training minutes summed over the epochs, resumed runs included)
    of a ``train.log`` (``([], 0.0)`` when there is none)."""
    rows, secs = [], 0.0
    for line in (log.read_text().splitlines() if log.is_file() else []):
        tok = line.split()
        if tok[:1] == ["epoch"] and "val_mm" in tok:
            rows.append([int(tok[1]) + 1, round(float(tok[tok.index("val_mm") + 1]), 4)])
            secs += float(tok[tok.index("seconds") + 1]) if "seconds" in tok else 0.0
    return rows, round(secs / 60, 1)


def _save(out: Path, res: dict) -> None:
    if distributed.rank() != 0:  # under torchrun only rank 0 writes
        return
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(res, indent=1) + "\n")


def run(out: Path, frames: int, test: int, epochs: list[int], seed: int, variants: list[str],
        partial: bool = False) -> dict:
    """Measure what is missing from ``out`` (``partial``: train nothing, score stopped runs' best.pt)."""
    import torch

    from training.data.procedural import make_rig

    from .checkpoint import load_decoder
    from .train import S2DArrays, TrainConfig, predict, train_s2d

    torch.set_num_threads(1)
    _, world = distributed.setup()
    res = json.loads(out.read_text()) if out.is_file() else {}
    res.setdefault("results", {})
    rig = make_rig()
    lm = np.asarray(rig.landmarks, np.int64)
    lap = MeshLaplacian(rig.faces, rig.num_vertices)
    masks = {"jaw_mm": np.asarray(rig.jaw_weights) > 0.5,
             "cheek_mm": np.linalg.norm(corrective_shape(rig), axis=-1) > 0.5}
    res.update({"rig": "ours (procedural, one subject)", "num_vertices": rig.num_vertices, "train_frames": frames,
                "test_frames": test, "shapes": ["jawOpen", *SHAPES], "seed": seed,
                "metric": "mean per-vertex Euclidean error (mm) on the held-out frames; jaw_mm: jaw vertices only "
                          "(skin weight > 0.5), cheek_mm: the corrective shape's vertices (> 0.5 mm)"})
    data = {}
    for name in variants:
        jaw, jaw_max = VARIANTS[name]
        w_tr, w_te = sample_weights(rig, frames, jaw_max, seed), sample_weights(rig, test, jaw_max, seed + 1)
        y_tr, y_te = pose(rig, w_tr, jaw), pose(rig, w_te, jaw)
        data[name] = (y_tr[:, lm], y_tr, y_te[:, lm], y_te)
        entry = res["results"].setdefault(name, {"jaw": jaw, "jaw_open_max": jaw_max})
        lin = np.tensordot(w_te, rig.shape_deltas, axes=(-1, 0)).astype(np.float32)
        part = np.linalg.norm(y_te - lin, axis=-1)
        entry["nonlinear_part_mm"] = round(float(part[:, masks["jaw_mm"]].mean()), 4)
        entry["nonlinear_part_cheek_mm"] = round(float(part[:, masks["cheek_mm"]].mean()), 4)
        entry["true_mm"] = round(float(np.linalg.norm(y_te, axis=-1).mean()), 4)
        if "linear_map" not in entry:
            m, c, ridge = fit_linear_map(y_tr[:, lm], y_tr)
            x_te = y_te[:, lm]
            pred = (x_te.reshape(len(x_te), -1) @ m + c).reshape(y_te.shape).astype(np.float32)
            entry["linear_map"] = {**scores(pred, y_te, masks, lap), "ridge": ridge}
            _save(out, res)
    for ep in epochs:  # every variant at the short count first, then the long one
        for name in variants:
            entry, key = res["results"][name], f"s2d_{ep}ep"
            folder = cache_root("s2d_nonlinear", f"{name}-{ep}ep-s{seed}")
            if key in entry:
                if "val_curve" not in entry[key] and (folder / "train.log").is_file():  # runs from before the curve
                    entry[key]["val_curve"] = read_log(folder / "train.log")[0]
                    _save(out, res)
                continue
            x_tr, y_tr, x_te, y_te = data[name]
            if partial:  # score the best checkpoint of a run that was stopped early, marked as such
                if (folder / "best.pt").is_file():
                    from .checkpoint import load_checkpoint

                    done = int(load_checkpoint(folder / "last.pt")["epoch"]) + 1
                    entry[f"{key}_stopped"] = {**scores(predict(load_decoder(folder / "best.pt"), x_te), y_te, masks, lap),
                                               "epochs": ep, "epochs_run": done,
                                               "val_curve": read_log(folder / "train.log")[0]}
                    _save(out, res)
                continue
            arr = S2DArrays(x_tr, y_tr, np.zeros(len(x_tr), np.int64), rig.neutral.astype(np.float32),
                            np.asarray(rig.faces, np.int64), lm, f"procedural one subject, {name}")
            cfg = TrainConfig(out=str(folder), epochs=ep, seed=seed, val_split="random", schedule="cosine",
                              threads=1, progress=False, resume=True)
            dec = load_decoder(train_s2d(arr, cfg))
            entry.pop(f"{key}_stopped", None)
            curve, minutes = read_log(folder / "train.log")
            entry[key] = {**scores(predict(dec, x_te), y_te, masks, lap), "epochs": ep, "processes": world,
                          "minutes": minutes, "val_curve": curve}
            if distributed.rank() == 0:
                print(f"{name} {key}: { {k: v for k, v in entry[key].items() if k != 'val_curve'} }",
                      file=sys.stderr, flush=True)
            _save(out, res)
    return res


def section(res: dict) -> str:
    """The docs/s2d.md block (between :data:`~.report_md.NONLINEAR_MARK`) of the results ``res``."""
    from .report_md import NONLINEAR_MARK

    epochs = sorted({int(k[4:].split("ep")[0]) for e in res["results"].values() for k in e if k.startswith("s2d_")})
    cols = ["linear map"] + [f"S2D-Dec {e} ep" for e in epochs]
    lines = [NONLINEAR_MARK[0], "\n## Where would S2D-Dec win? Non-linear data vs training length (rig `ours`)\n",
             ", ".join(f"`{c}`" for c in res.get("commands") or [res.get("command", "python -m training.s2d.nonlinear")])
             + f": {res['rig']}, {res['train_frames']} "
             f"training / {res['test_frames']} held-out frames of random weights (jawOpen + {len(res['shapes']) - 1} "
             "mouth/brow shapes), the same frames for every decoder. Mean per-vertex error (mm) over all vertices; "
             "in brackets over the jaw's vertices / the corrective shape's vertices. `non-linear part` = how far "
             "the data is from the linear blend of the same weights, on the jaw / the corrective shape's vertices (mm).\n",
             "| data | non-linear part mm (jaw / cheek) | " + " | ".join(cols) + " |", "|---" * (len(cols) + 2) + "|"]
    for name, e in res["results"].items():
        cells = []
        for key in ["linear_map"] + [f"s2d_{ep}ep" for ep in epochs]:
            r = e.get(key) or e.get(f"{key}_stopped")
            cells.append("-" if r is None else f"{r['mm']:.4f} ({r['jaw_mm']:.3f} / {r['cheek_mm']:.3f})"
                         + (f", {r['minutes']:.0f} min" if "minutes" in r else "")
                         + (f" on {r['processes']} processes" if r.get("processes", 1) > 1 else "")
                         + (f", stopped after {r['epochs_run']} of {r['epochs']} epochs" if "epochs_run" in r else ""))
        lines.append(f"| `{name}` (jaw {e['jaw']}, jawOpen <= {e['jaw_open_max']:g}) | {e['nonlinear_part_mm']:.3f} / "
                     f"{e.get('nonlinear_part_cheek_mm', float('nan')):.3f} | "
                     + " | ".join(cells) + " |")
    if any(k.startswith("s2d_") for e in res["results"].values() for k in e):
        lines.append(f"\n![S2D-Dec error vs epochs](img/{PLOT})\n")
    lines.append(NONLINEAR_MARK[1])
    return "\n".join(lines) + "\n"


def write_section(res: dict, markdown: Path) -> None:
    """The docs block into ``markdown`` and the plot into ``img/`` beside it."""
    from .nonlinear_plot import plot_epochs
    from .report_md import NONLINEAR_MARK, splice

    if any(k.startswith("s2d_") for e in res["results"].values() for k in e):
        plot_epochs(res, markdown.parent / "img" / PLOT)
    with atomic_path(markdown) as tmp:
        tmp.write_text(splice(markdown.read_text() if markdown.is_file() else "", section(res), NONLINEAR_MARK))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=1400)
    ap.add_argument("--test", type=int, default=400)
    ap.add_argument("--epochs", default="8,32", help="comma-separated S2D-Dec epoch counts")
    ap.add_argument("--variants", default="corrective,hinge-wide,linear-wide")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=repo_root() / "docs" / "results" / "s2d_nonlinear.json")
    ap.add_argument("--markdown", type=Path, default=repo_root() / "docs" / "s2d.md")
    ap.add_argument("--report", action="store_true", help="only write the docs/s2d.md block from --out")
    ap.add_argument("--partial", action="store_true",
                    help="train nothing: score the best checkpoint of runs stopped early (<key>_stopped)")
    a = ap.parse_args(argv)
    if a.report:
        write_section(json.loads(a.out.read_text()), a.markdown)
        return 0
    res = run(a.out, a.frames, a.test, [int(e) for e in a.epochs.split(",") if e], a.seed, a.variants.split(","),
              a.partial)
    if distributed.rank() == 0:
        cmd = distributed.launch_command("training.s2d.nonlinear") + " " + " ".join(
            argv if argv is not None else sys.argv[1:])
        res["commands"] = [c for c in res.get("commands", [res.get("command")]) if c and c != cmd] + [cmd]
        res["command"] = cmd
        _save(a.out, res)
        write_section(res, a.markdown)
        print(json.dumps({k: v for k, v in res.items() if k != "results"}, indent=1))
    distributed.teardown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
