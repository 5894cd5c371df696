"""Train S2D-Dec: landmark displacements (F, 68, 3) mm -> dense displacements (F, N, 3) mm.

Library: :func:`train_s2d` (``FaceData`` or :class:`S2DArrays` + :class:`TrainConfig` -> checkpoint
path), :func:`prepare_arrays`, :func:`predict`. CLI::

    python -m training.s2d.train --data X.npz --out DIR [--epochs 50 --batch 16 --lr 1e-3 --seed 0
        --frame-step 1 --val-fraction 0.1 --val-split subject --loss dr+wpr --schedule constant|cosine
        --resume --max-minutes M]

Adam, lr 1e-3, batch 16 (paper). The input of a frame is ``frame - neutral`` at the landmarks, the
target ``frame - neutral`` everywhere (neutral = the frame's subject's neutral). The validation split
is by subject (seeded choice of subjects) or random frames. ``DIR/best.pt`` keeps the lowest
validation error (mean per-vertex Euclidean error, mm), ``DIR/last.pt`` the state to ``--resume``
from, ``DIR/train.log`` one line per epoch. Deterministic from ``--seed``: seeded init, per-epoch
seeded shuffling (``DistributedSampler(seed).set_epoch``), deterministic algorithms. Under
``torchrun --nproc_per_node K`` it trains with DistributedDataParallel (gloo); the global batch is
``batch`` (``batch // K`` per process) and only rank 0 writes files.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime.errors import InputError
from torch import nn
from torch.utils.data import DataLoader, DistributedSampler, TensorDataset

from training import distributed
from training.data.dataset import FaceData

from .checkpoint import hierarchy_to_tensors, load_checkpoint, save_checkpoint
from .decoder import S2DDecoder
from .hierarchy import build_hierarchy
from .losses import S2DLoss, landmark_weights, vertex_error_mm


@dataclass
class TrainConfig:
    """Training settings (the defaults are the paper's where it gives them)."""

    out: str = "runs/s2d"
    epochs: int = 50
    batch: int = 16
    lr: float = 1e-3
    seed: int = 0
    frame_step: int = 1
    val_fraction: float = 0.1
    val_split: str = "subject"  # "subject" or "random"
    loss: str = "dr+wpr"  # "dr", "dr+pr", "dr+wpr"
    schedule: str = "constant"  # learning rate: "constant" (paper) or "cosine" (to lr / 100 at the end)
    beta1: float = 1.0
    beta2: float = 0.1
    channels: tuple[int, ...] = (128, 64, 32, 32, 16)
    levels: int = 4
    factor: int = 4
    spiral_length: int = 9
    dilation: int = 1
    threads: int = 1
    resume: bool = False
    max_minutes: float | None = None  # stop after the epoch that passes this budget
    progress: bool = True
    train_command: str = ""
    extra: dict = field(default_factory=dict)


@dataclass
class S2DArrays:
    """Training arrays: ``landmark_disp`` (F, 68, 3), ``disp`` (F, N, 3) mm, ``groups`` (F,) subject per
    frame, the template ``neutral`` (N, 3) mm, ``faces`` (F', 3), ``landmarks`` (68,)."""

    landmark_disp: np.ndarray
    disp: np.ndarray
    groups: np.ndarray
    neutral: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray
    source: str = ""


def prepare_arrays(data: FaceData, frame_step: int = 1) -> S2DArrays:
    """Every ``frame_step``-th frame of every take, as displacements from its subject's neutral."""
    if not data.takes:
        raise InputError("the training data holds no takes; generate or read a data set first")
    lm = np.asarray(data.landmarks, np.int64)
    xs, ys, gs = [], [], []
    for t in data.takes:
        d = (t.vertices[::frame_step] - data.neutrals[t.subject][None]).astype(np.float32)
        xs.append(d[:, lm])
        ys.append(d)
        gs.extend([t.subject] * len(d))
    neutral = np.mean([data.neutrals[s] for s in data.subjects], axis=0).astype(np.float32)
    return S2DArrays(np.concatenate(xs), np.concatenate(ys), np.asarray(gs), neutral,
                     np.asarray(data.faces, np.int64), lm, data.source)


def split_indices(groups: np.ndarray, fraction: float, by: str, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Train/validation frame indices: whole subjects (``by="subject"``, >= 2 subjects) or random frames."""
    n = len(groups)
    rng = np.random.default_rng(seed)
    if fraction <= 0:
        return np.arange(n), np.arange(0)
    subjects = np.unique(groups)
    if by == "subject" and len(subjects) >= 2:
        k = min(len(subjects) - 1, max(1, int(round(fraction * len(subjects)))))
        val = np.isin(groups, rng.permutation(subjects)[:k])
    elif by in ("subject", "random"):
        val = np.zeros(n, bool)
        val[rng.permutation(n)[:max(1, int(round(fraction * n)))]] = True
    else:
        raise ValueError(f"val_split must be 'subject' or 'random', got {by!r}")
    return np.flatnonzero(~val), np.flatnonzero(val)


@torch.no_grad()
def predict(decoder: S2DDecoder, landmark_disp: np.ndarray, batch: int = 256) -> np.ndarray:
    """Dense displacements (B, N, 3) mm float32 of landmark displacements (B, 68, 3) mm."""
    x = np.asarray(landmark_disp, np.float32)
    if x.ndim != 3 or x.shape[1:] != (decoder.landmarks, 3):
        raise InputError(f"landmark displacements must have shape (B, {decoder.landmarks}, 3), got {x.shape}")
    was = decoder.training
    decoder.eval()
    out = [decoder(torch.from_numpy(x[i:i + batch])).numpy() for i in range(0, len(x), batch)]
    decoder.train(was)
    return np.concatenate(out) if out else np.zeros((0, decoder.num_vertices, 3), np.float32)


@torch.no_grad()
def evaluate_mm(decoder: nn.Module, x: torch.Tensor, y: torch.Tensor, batch: int = 64) -> float:
    """Mean per-vertex Euclidean error (mm) over frames."""
    if len(x) == 0:
        return float("nan")
    decoder.eval()
    tot = sum(float(vertex_error_mm(decoder(x[i:i + batch]), y[i:i + batch])) * len(x[i:i + batch])
              for i in range(0, len(x), batch))
    return tot / len(x)


def _scale(a: np.ndarray) -> float:
    s = float(np.std(a))
    return s if np.isfinite(s) and s > 1e-8 else 1.0


def learning_rate(cfg: TrainConfig, epoch: float, minutes: float = 0.0) -> float:
    """The learning rate at a (fractional) epoch after ``minutes`` of training: constant, or a cosine from
    ``lr`` to ``lr / 100`` over the epochs or the ``max_minutes`` budget, whichever ends first."""
    if cfg.schedule == "constant":
        return cfg.lr
    if cfg.schedule == "cosine":
        t = epoch / max(cfg.epochs, 1)
        if cfg.max_minutes:
            t = max(t, minutes / cfg.max_minutes)
        t = min(max(t, 0.0), 1.0)
        # a Python float: a numpy scalar in the optimizer state makes last.pt unreadable to the safe loader
        return float(cfg.lr * (0.01 + 0.99 * 0.5 * (1.0 + np.cos(np.pi * t))))
    raise ValueError(f"schedule must be 'constant' or 'cosine', got {cfg.schedule!r}")


def _log(path: Path, line: str) -> None:
    with open(path, "a") as f:
        f.write(line + "\n")


def train_s2d(data: FaceData | S2DArrays, config: TrainConfig | None = None) -> Path:
    """Train (or resume) S2D-Dec; returns the path of ``best.pt`` (``last.pt`` without validation)."""
    cfg = config or TrainConfig()
    rank, world = distributed.setup()
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True, warn_only=True)
    arr = prepare_arrays(data, cfg.frame_step) if isinstance(data, FaceData) else data
    out = Path(cfg.out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    tr, va = split_indices(arr.groups, cfg.val_fraction, cfg.val_split, cfg.seed)
    x, y = torch.from_numpy(arr.landmark_disp), torch.from_numpy(arr.disp)
    h = build_hierarchy(arr.neutral, arr.faces, cfg.levels, cfg.factor, cfg.spiral_length, cfg.dilation)
    torch.manual_seed(cfg.seed)
    model = S2DDecoder(h, landmarks=len(arr.landmarks), channels=tuple(cfg.channels),
                       in_scale=_scale(arr.landmark_disp[tr]), out_scale=_scale(arr.disp[tr]))
    weights = landmark_weights(arr.neutral, arr.landmarks, arr.faces)
    loss_fn = S2DLoss(weights, cfg.loss, cfg.beta1, cfg.beta2)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start, best = 0, float("inf")
    last_path, best_path, log_path = out / "last.pt", out / "best.pt", out / "train.log"
    if cfg.resume and last_path.is_file():
        ck = load_checkpoint(last_path)
        model.load_state_dict(ck["state_dict"])
        opt.load_state_dict(ck["optimizer"])
        torch.set_rng_state(ck["rng"])
        start, best = int(ck["epoch"]) + 1, float(ck["best_val"])
    net = torch.nn.parallel.DistributedDataParallel(model) if world > 1 else model
    ds = TensorDataset(x[tr], y[tr])
    sampler = DistributedSampler(ds, num_replicas=world, rank=rank, shuffle=True, seed=cfg.seed)
    loader = DataLoader(ds, batch_size=max(1, cfg.batch // world), sampler=sampler, num_workers=0)
    xv, yv = x[va], y[va]
    meta = {"config": {**model.config(), "spiral_length": cfg.spiral_length, "dilation": cfg.dilation,
                       "levels": cfg.levels, "factor": cfg.factor, "loss": cfg.loss, "beta1": cfg.beta1,
                       "beta2": cfg.beta2, "train": {k: v for k, v in asdict(cfg).items() if k != "extra"}},
            "hierarchy": hierarchy_to_tensors(h), "topology_hash": h.topology_hash,
            "num_vertices": int(arr.neutral.shape[0]), "landmarks": torch.from_numpy(arr.landmarks),
            "neutral": torch.from_numpy(arr.neutral), "faces": torch.from_numpy(arr.faces),
            "units": "mm", "train_command": cfg.train_command or f"train_s2d({cfg!r})",
            "data_source": arr.source}
    if rank == 0 and start == 0:
        zero_mm = float(np.linalg.norm(arr.disp[va], axis=-1).mean()) if len(va) else float("nan")
        _log(log_path, f"# S2D-Dec {len(tr)} train / {len(va)} val frames (zero-predictor val_mm {zero_mm:.4f}), "
                       f"N={arr.neutral.shape[0]}, "
                       f"levels {h.sizes}, world {world}, {meta['train_command']}")
    t_start = time.time()
    for epoch in range(start, cfg.epochs):
        t0 = time.time()
        sampler.set_epoch(epoch)
        net.train()
        tot = dr_sum = pr_sum = 0.0
        it = loader
        if cfg.progress and rank == 0:
            from tqdm import tqdm
            it = tqdm(loader, desc=f"epoch {epoch}", leave=False, file=sys.stderr)
        for i, (xb, yb) in enumerate(it):
            for group in opt.param_groups:
                group["lr"] = learning_rate(cfg, epoch + i / max(len(loader), 1), (time.time() - t_start) / 60)
            opt.zero_grad(set_to_none=True)
            loss, parts = loss_fn(net(xb), yb)
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(xb)
            dr_sum += parts["dr"] * len(xb)
            pr_sum += parts["pr"] * len(xb)
        seen = len(sampler) or 1
        val_mm = evaluate_mm(model, xv, yv)
        score = val_mm if len(va) else tot / seen
        is_best = score < best
        best = min(best, score)
        secs = time.time() - t0
        if rank == 0:
            state = {**meta, "state_dict": model.state_dict(), "epoch": epoch, "val_mm": val_mm,
                     "best_val": best}
            if is_best:
                save_checkpoint(best_path, state)
            save_checkpoint(last_path, {**state, "optimizer": opt.state_dict(), "rng": torch.get_rng_state()})
            _log(log_path, f"epoch {epoch} loss {tot / seen:.5f} dr {dr_sum / seen:.5f} pr {pr_sum / seen:.5f} "
                           f"val_mm {val_mm:.4f} best {best:.4f} seconds {secs:.1f}")
        if cfg.max_minutes is not None and time.time() - t_start > 60 * cfg.max_minutes:
            break
    distributed.barrier(world)
    return best_path if len(va) else last_path


def _command(args: list[str]) -> str:
    return distributed.launch_command("training.s2d.train") + " " + " ".join(args)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Train S2D-Dec on a FaceData .npz (mm).")
    p.add_argument("--data", required=True, help="FaceData .npz (training.data.dataset.FaceData.save)")
    p.add_argument("--out", required=True, help="output folder (best.pt, last.pt, train.log)")
    p.add_argument("--epochs", type=int, default=50)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frame-step", type=int, default=1)
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--val-split", choices=("subject", "random"), default="subject")
    p.add_argument("--loss", choices=("dr", "dr+pr", "dr+wpr"), default="dr+wpr")
    p.add_argument("--schedule", choices=("constant", "cosine"), default="constant",
                   help="learning rate over the epochs: constant (paper) or cosine decay to lr/100")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    cfg = TrainConfig(out=a.out, epochs=a.epochs, batch=a.batch, lr=a.lr, seed=a.seed, frame_step=a.frame_step,
                      val_fraction=a.val_fraction, val_split=a.val_split, loss=a.loss, schedule=a.schedule,
                      threads=a.threads,
                      resume=a.resume, max_minutes=a.max_minutes, progress=not a.no_progress,
                      train_command=_command(argv if argv is not None else sys.argv[1:]))
    path = train_s2d(FaceData.load(a.data), cfg)
    if distributed.rank() == 0:
        print(path)
    distributed.teardown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
