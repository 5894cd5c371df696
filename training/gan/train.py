"""Train Motion3DGAN (paper Sec. 3.1, eqs. 2-6) on a transition set; CLI and library.

``python -m training.gan.train --transitions X.npz --out DIR [--iters N --batch 128 --seed S --resume]``

* Reference point ``p``: the Karcher mean of the training unit SRVFs (``sphere.karcher_mean``); real
  motions enter as ``log_p(q)`` (exact maps, no clipping), generated ones as ``log_p(exp_p(G(z, c)))``.
* The amplitude (curve length) is generated as a standardised log-amplitude, judged by the critic as an
  extra input and pulled by the L1 reconstruction together with the tangent vector.
* WGAN-GP, lambda = 10, ``n_critic`` = 5; generator loss ``alpha1 L_adv + alpha2 L_r`` (1 and 10);
  Adam lr 1e-4, betas (0.5, 0.9), batch 128.
* Multi-process: under ``torchrun --nproc_per_node K`` each process takes ``batch / K`` samples and the
  gradients are all-reduced (averaged) over gloo before every optimiser step: the same maths as DDP,
  written out because DDP's reducer does not support the double backward of the gradient penalty.
  Process 0 writes the log and the checkpoints.
* Checkpoints ``DIR/last.pt`` (every ``--ckpt-every`` iterations, for ``--resume``) and ``DIR/final.pt``
  hold the networks, optimisers, configs, labels, ``p``, prototypes, amplitude stats, the command and the
  data source. Deterministic from ``--seed`` (single process, fixed thread count).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime import errors, sphere
from facemotion_runtime._atomic import atomic_path
from tqdm import tqdm

from training import distributed
from training.data.transitions import Transitions

from . import sphere_torch as st
from .aux_classifier import fit_label_classifier, label_loss
from .losses import critic_loss, generator_loss
from .models import (
    DIM,
    SAMPLES,
    Critic,
    ExportGenerator,
    Generator,
    LabelClassifier,
    ModelConfig,
    adapt_critic_state,
    adapt_generator_state,
    end_displacement,
)


@dataclass
class TrainConfig:
    iters: int = 3000
    batch: int = 128
    seed: int = 0
    lr: float = 1e-4
    betas: tuple[float, float] = (0.5, 0.9)
    n_critic: int = 5
    gp_weight: float = 10.0
    alpha_adv: float = 1.0
    alpha_rec: float = 10.0
    alpha_div: float = 0.0  # mode-seeking weight (0: the paper's loss)
    rec_samples: int = 1  # >1: L_r against the nearest of this many samples per real one (1: the paper's L1)
    alpha_cls: float = 0.0  # weight of the auxiliary label classifier's cross-entropy (0: the paper's loss)
    cls_steps: int = 600  # training steps of that classifier (on the real motions, before the GAN)
    init: str | None = None  # fine-tune: start the networks from this checkpoint (a fresh run only)
    log_every: int = 50
    ckpt_every: int = 500
    max_minutes: float | None = None  # stop early (and say so in the log) when the wall time runs out
    model: ModelConfig = field(default_factory=ModelConfig)


@dataclass
class Prepared:
    """Training tensors: tangent vectors at ``p`` and standardised log-amplitudes."""

    p: np.ndarray  # (29, 68, 3) unit SRVF
    v: torch.Tensor  # (M, 29, 204) float32
    a: torch.Tensor  # (M,) standardised log-amplitude
    start: torch.Tensor
    end: torch.Tensor
    log_amp_mean: float
    log_amp_std: float


def prepare(data: Transitions) -> Prepared:
    """Karcher mean, log maps and amplitude statistics of the training set (float64 numpy; then tensors)."""
    unit = np.asarray(data.unit, np.float64)
    p = sphere.karcher_mean(unit)
    v = sphere.log_map(p, unit).reshape(len(data), SAMPLES, DIM)
    log_amp = np.log(np.maximum(np.asarray(data.amplitude, np.float64), 1e-12))
    mu, sd = float(log_amp.mean()), float(max(log_amp.std(), 1e-6))
    return Prepared(p, torch.from_numpy(v).float(), torch.from_numpy((log_amp - mu) / sd).float(),
                    torch.from_numpy(np.asarray(data.start, np.int64)), torch.from_numpy(np.asarray(data.end, np.int64)),
                    mu, sd)


def train(data: Transitions | str | os.PathLike, out: str | os.PathLike, cfg: TrainConfig | None = None,
          resume: bool = False, command: str | None = None, progress: bool = True) -> Path:
    """Train and return the path of ``final.pt`` (written by process 0)."""
    cfg = cfg or TrainConfig()
    source = str(data) if isinstance(data, (str, os.PathLike)) else data.source
    data = Transitions.load(data) if isinstance(data, (str, os.PathLike)) else data
    if len(data) < 2:
        raise errors.InputError("Motion3DGAN needs at least 2 training transitions")
    rank, world = distributed.setup()
    if cfg.batch % world:
        raise errors.InputError(f"--batch {cfg.batch} must be divisible by the {world} processes")
    out = Path(out)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    prep = prepare(data)
    cfg.model.num_labels = len(data.labels)
    torch.manual_seed(cfg.seed)
    G = Generator(cfg.model, torch.from_numpy(prep.p).float())
    D = Critic(cfg.model)
    if cfg.model.critic_sees_end:
        with torch.no_grad():
            mu, sd = torch.tensor(prep.log_amp_mean), torch.tensor(prep.log_amp_std)
            moves = end_displacement(G.p, prep.v, prep.a, mu, sd)
        D.set_reference(G.p, prep.log_amp_mean, prep.log_amp_std, float(moves.pow(2).mean().sqrt()))
    opt_g = torch.optim.Adam(G.parameters(), lr=cfg.lr, betas=cfg.betas)
    opt_d = torch.optim.Adam(D.parameters(), lr=cfg.lr, betas=cfg.betas)
    rng = torch.Generator().manual_seed(cfg.seed * 1000 + rank + 1)
    start_iter, history, wall0, previous, ck = 0, [], 0.0, None, None
    if resume and (out / "last.pt").is_file():
        ck = torch.load(out / "last.pt", weights_only=False)
        previous = ck.get("train_command")
        G.load_state_dict(ck["generator"])
        D.load_state_dict(ck["critic"])
        opt_g.load_state_dict(ck["opt_g"])
        opt_d.load_state_dict(ck["opt_d"])
        rng.set_state(ck["rng"][rank] if rank < len(ck["rng"]) else ck["rng"][0])
        start_iter, history, wall0 = ck["iteration"], ck["history"], ck["wall_time_s"]
    elif cfg.init:
        ck = load_checkpoint(cfg.init)
        G.load_state_dict(adapt_generator_state(ck["generator"], G))
        D.load_state_dict(adapt_critic_state(ck["critic"], D))
        previous = f"init from {cfg.init} ({ck.get('iteration')} iterations of: {ck.get('train_command')})"
    clf, clf_acc = None, None
    if cfg.alpha_cls > 0:  # the auxiliary label classifier: from the checkpoint resumed, else trained on the real motions
        if ck is not None and ck.get("label_classifier") is not None and resume:
            clf = LabelClassifier(cfg.model)
            clf.load_state_dict(ck["label_classifier"])
            clf.eval().requires_grad_(False)
            clf_acc = ck.get("label_classifier_train_accuracy")
        else:
            clf, clf_acc = fit_label_classifier(prep.v, prep.a, prep.start, prep.end, cfg.model, cfg.seed,
                                                cfg.cls_steps)
    bl = cfg.batch // world
    M = len(prep.v)
    p32 = G.p

    def real_batch():
        idx = torch.randint(0, M, (bl,), generator=rng)
        return prep.v[idx], prep.a[idx], prep.start[idx], prep.end[idx]

    def fake(s, e, with_noise=False):
        z = torch.randn(bl, cfg.model.noise_dim, generator=rng)
        v, a = G(z, s, e)
        v = st.log_map(p32, st.exp_map(p32, v, dims=2), dims=2)
        return (v, a, z) if with_noise else (v, a)

    meta = {"config": {k: v for k, v in asdict(cfg).items() if k != "model"}, "model_config": cfg.model.to_dict(),
            "labels": data.labels, "p": prep.p.astype(np.float32), "prototypes": data.prototypes.astype(np.float32),
            "amplitude_stats": {"log_mean": prep.log_amp_mean, "log_std": prep.log_amp_std,
                                "min": float(data.amplitude.min()), "max": float(data.amplitude.max())},
            "neutral_scale_mm": data.neutral_scale_mm,
            "train_command": (f"{previous} ; then: " if previous else "") + (command or "library call"),
            "data_source": source, "num_train": M, "world_size": world,
            "label_classifier": None if clf is None else clf.state_dict(),
            "label_classifier_train_accuracy": clf_acc}

    def save(name: str, it: int, wall: float) -> None:
        rngs = distributed.gather(rng.get_state(), world)
        if rank != 0:
            return
        ck = dict(meta, generator=G.state_dict(), critic=D.state_dict(), opt_g=opt_g.state_dict(),
                  opt_d=opt_d.state_dict(), iteration=it, history=history, wall_time_s=wall, rng=rngs)
        with atomic_path(out / name) as tmp:
            torch.save(ck, tmp)

    log = open(out / "train.log", "a") if rank == 0 else None
    run0 = time.perf_counter()
    t0 = run0 - wall0  # wall time counts across resumed runs; --max-minutes is per run
    bar = tqdm(range(start_iter, cfg.iters), initial=start_iter, total=cfg.iters, disable=not progress or rank,
               desc="Motion3DGAN", unit="it")
    for it in bar:
        for _ in range(cfg.n_critic):
            rv, ra, s, e = real_batch()
            with torch.no_grad():
                fv, fa = fake(s, e)
            loss_d, logs_d = critic_loss(D, rv, ra, fv, fa, s, e, cfg.gp_weight, rng)
            opt_d.zero_grad(set_to_none=True)
            loss_d.backward()
            distributed.average_gradients(D, world)
            opt_d.step()
        rv, ra, s, e = real_batch()
        fv, fa, z1 = fake(s, e, with_noise=True)
        if cfg.rec_samples > 1:
            more = [fake(s, e) for _ in range(cfg.rec_samples - 1)]
            fv = torch.stack([fv] + [m[0] for m in more])
            fa = torch.stack([fa] + [m[1] for m in more])
        second = None
        if cfg.alpha_div > 0:
            fv2, fa2, z2 = fake(s, e, with_noise=True)
            second = (fv2, fa2, z1, z2)
        loss_g, logs_g = generator_loss(D, fv, fa, rv, ra, s, e, cfg.alpha_adv, cfg.alpha_rec, cfg.alpha_div, second)
        if clf is not None:  # every generated sample should still read as its label pair
            m = len(fv) if fv.dim() == 4 else 1
            cls = label_loss(clf, fv.reshape(-1, SAMPLES, DIM), fa.reshape(-1), s.repeat(m), e.repeat(m))
            loss_g = loss_g + cfg.alpha_cls * cls
            logs_g["cls"] = float(cls.detach())
        opt_g.zero_grad(set_to_none=True)
        loss_g.backward()
        distributed.average_gradients(G, world)
        opt_g.step()
        if (it + 1) % cfg.log_every == 0 or it + 1 == cfg.iters:
            rec = {"iter": it + 1, "time_s": round(time.perf_counter() - t0, 2), **logs_d, **logs_g}
            history.append(rec)
            if log:
                log.write(json.dumps(rec) + "\n")
                log.flush()
            bar.set_postfix(w=f"{logs_d['wdist']:.3f}", rec=f"{logs_g['rec']:.3f}")
        if (it + 1) % cfg.ckpt_every == 0:
            save("last.pt", it + 1, time.perf_counter() - t0)
        if cfg.max_minutes is not None and distributed.any_process(time.perf_counter() - run0 > 60 * cfg.max_minutes, world):
            break
    done = it + 1 if cfg.iters > start_iter else start_iter
    wall = time.perf_counter() - t0
    save("last.pt", done, wall)
    save("final.pt", done, wall)
    if log:
        log.write(json.dumps({"done": done, "requested": cfg.iters, "cpu_wall_s": round(wall, 1), "threads": torch.get_num_threads(),
                              "world_size": world}) + "\n")
        log.close()
    return out / "final.pt"


def load_checkpoint(checkpoint: str | os.PathLike | dict) -> dict:
    """A checkpoint dict (from a path or passed through)."""
    if isinstance(checkpoint, dict):
        return checkpoint
    if not os.path.isfile(checkpoint):
        raise errors.ModelError(f"Motion3DGAN checkpoint {checkpoint} not found; train one with training.gan.train")
    return torch.load(checkpoint, weights_only=False, map_location="cpu")


def load_generator(checkpoint: str | os.PathLike | dict) -> ExportGenerator:
    """The generator with the ONNX contract ``(z (B,128) f32, start (B,) i64, end (B,) i64) ->
    (srvf (B, 29, 68, 3) unit f32, amplitude (B,) f32)``, in eval mode."""
    ck = load_checkpoint(checkpoint)
    G = Generator(ModelConfig(**ck["model_config"]), torch.from_numpy(np.asarray(ck["p"])).float())
    G.load_state_dict(ck["generator"])
    stats = ck["amplitude_stats"]
    return ExportGenerator(G, stats["log_mean"], stats["log_std"]).eval()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m training.gan.train", description=__doc__.splitlines()[0])
    ap.add_argument("--transitions", required=True, help="transition set .npz (training.data.augment)")
    ap.add_argument("--out", required=True, help="output folder for train.log, last.pt and final.pt")
    ap.add_argument("--iters", type=int, default=TrainConfig.iters, help="generator iterations")
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-critic", type=int, default=5)
    ap.add_argument("--lr", type=float, default=TrainConfig.lr, help="Adam learning rate (paper: 1e-4)")
    ap.add_argument("--alpha-rec", type=float, default=TrainConfig.alpha_rec, help="L1 reconstruction weight (paper: 10)")
    ap.add_argument("--alpha-div", type=float, default=TrainConfig.alpha_div,
                    help="mode-seeking weight (0: off, the paper's loss)")
    ap.add_argument("--rec-samples", type=int, default=TrainConfig.rec_samples,
                    help="L1 against the nearest of this many generated samples per real one (1: the paper's)")
    ap.add_argument("--alpha-cls", type=float, default=TrainConfig.alpha_cls,
                    help="weight of an auxiliary label classifier's cross-entropy on the generated samples (0: off)")
    ap.add_argument("--amp-from-motion", action="store_true",
                    help="the amplitude head also sees the motion features (a fine-tune from an older checkpoint "
                         "starts it with zero weights on them)")
    ap.add_argument("--critic-sees-end", action="store_true",
                    help="the critic also sees each motion's end move x_T - x_0 (its new weights start at zero "
                         "in a fine-tune from an older checkpoint)")
    ap.add_argument("--init", default=None, help="fine-tune: start the networks from this checkpoint")
    ap.add_argument("--ckpt-every", type=int, default=500)
    ap.add_argument("--threads", type=int, default=1, help="torch threads per process")
    ap.add_argument("--max-minutes", type=float, default=None, help="stop early after this wall time")
    ap.add_argument("--resume", action="store_true", help="continue from DIR/last.pt")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = TrainConfig(iters=args.iters, batch=args.batch, seed=args.seed, n_critic=args.n_critic, lr=args.lr,
                      ckpt_every=args.ckpt_every, max_minutes=args.max_minutes, alpha_rec=args.alpha_rec,
                      alpha_div=args.alpha_div, rec_samples=args.rec_samples, alpha_cls=args.alpha_cls,
                      init=args.init)
    cfg.model.amp_from_motion = args.amp_from_motion
    cfg.model.critic_sees_end = args.critic_sees_end
    command = "python -m training.gan.train " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    try:
        path = train(args.transitions, args.out, cfg, resume=args.resume, command=command)
    except errors.FaceMotionError as exc:
        sys.exit(f"error: {exc}")
    rank = distributed.rank()
    distributed.teardown()
    if rank == 0:
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
