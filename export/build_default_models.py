"""Train the default models on our procedural face and export them into ``models/``.

    python -m export.build_default_models [--out models] [--seed 0] [--s2d-epochs 30] [--s2d-minutes 25]
        [--s2d-schedule cosine] [--s2d-frame-step 4] [--gan-iters 2200] [--threads 1] [--reuse] [--quick]

The one documented way to produce what ships (only our own procedural face feeds it):

1. ``training.data.synth.presets.cached_preset('coma-like', 'ours', seed)``: the synthetic CoMA-like
   4D data set on the procedural rig (``training/data/procedural``), cached in ``$FACEMOTION_CACHE``;
2. S2D-Dec: ``training.s2d.train.train_s2d`` on its frames (cosine learning-rate decay over the epochs or
   the time budget, whichever ends first: it beat the paper's constant rate in the evaluation's Table 4);
3. Motion3DGAN: ``training.data.augment.augment`` (real + geodesic-augmented transitions), then
   ``training.gan.train.train``;
4. export (``export.export_decoder`` / ``export.export_generator``), ``face.ply`` (the decoder's template
   neutral, mm), ``manifest.json``;
5. checks: torch vs onnxruntime on random and real inputs at batch 1 and 17, the runtime loading the
   folder, model sizes; written to ``docs/results/export_parity.json``.

Checkpoints and intermediate files go to ``$FACEMOTION_CACHE/default-models/`` (``--work``).
``--quick`` is a smoke run (few epochs/iterations) into a scratch folder, never into ``models/``.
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
from facemotion_runtime.models import DECODER_FILE, FACE_FILE, GENERATOR_FILE

from .export_decoder import export_decoder_checkpoint
from .export_generator import export_generator_checkpoint
from .manifest import write_manifest
from .onnx_export import max_abs_errors

REPO = Path(__file__).resolve().parents[1]
MAX_MODEL_BYTES = 8 * 2**20
PRESET, RIG = "coma-like", "ours"


def _cache() -> Path:
    from training.cache import cache_root

    return cache_root("default-models")


def train_decoder(data, work: Path, epochs: int, minutes: float, frame_step: int, seed: int, threads: int,
                  command: str, schedule: str = "cosine") -> Path:
    from training.s2d.train import TrainConfig, train_s2d

    cfg = TrainConfig(out=str(work / "s2d"), epochs=epochs, seed=seed, threads=threads, max_minutes=minutes,
                      frame_step=frame_step, schedule=schedule, train_command=command)
    return train_s2d(data, cfg)


def train_generator(data, work: Path, iters: int, seed: int, threads: int, command: str,
                    reuse: bool = False, preset: str = PRESET) -> tuple[Path, object]:
    from training.data.augment import augment
    from training.data.synth.presets import get_preset
    from training.data.transitions import Transitions
    from training.gan.train import TrainConfig, train

    torch.set_num_threads(threads)
    if reuse and (work / "gan" / "final.pt").is_file() and (work / "transitions.npz").is_file():
        return work / "gan" / "final.pt", Transitions.load(work / "transitions.npz")
    trans = augment(data, get_preset(preset).labels, seed=seed)
    trans_path = trans.save(work / "transitions.npz")
    # lr 5e-4, batch 64: the settings docs/gan.md evaluates (the paper's 1e-4 / 128 needs far more iterations
    # than a 2-core CPU gives in reasonable time; see docs/gan.md)
    cfg = TrainConfig(iters=iters, seed=seed, lr=5e-4, batch=64, ckpt_every=max(50, iters // 5))
    ckpt = train(trans_path, work / "gan", cfg,
                 command=command)
    return ckpt, trans


def parity(out: Path, s2d_ckpt: Path, gan_ckpt: Path, data, trans, seed: int) -> dict:
    """torch vs onnxruntime max abs errors, random and real inputs, batch 1 and 17."""
    from training.gan.train import load_generator
    from training.s2d.checkpoint import load_decoder

    dec, gen = load_decoder(s2d_ckpt), load_generator(gan_ckpt)
    g = torch.Generator().manual_seed(seed)
    lm = np.asarray(data.landmarks, np.int64)
    frames = np.concatenate([t.vertices - data.neutrals[t.subject][None] for t in data.takes[:8]])[:, lm]
    pick = np.random.default_rng(seed).choice(len(frames), 17, replace=False)
    labels = len(np.unique(trans.start))
    res: dict = {"decoder_mm": {}, "generator_srvf": {}, "generator_amplitude_rel": {}}
    for b in (1, 17):
        real = torch.as_tensor(frames[pick[:b]], dtype=torch.float32)
        for kind, x in (("random", torch.randn(b, 68, 3, generator=g) * float(real.std())), ("real", real)):
            res["decoder_mm"][f"{kind}_b{b}"] = max_abs_errors(dec, out / DECODER_FILE,
                                                               {"landmark_displacement": x})["displacement"]
        z = torch.randn(b, 128, generator=g)
        pairs = {"random": (torch.randint(0, labels, (b,), generator=g), torch.randint(0, labels, (b,), generator=g)),
                 "real": (torch.as_tensor(trans.start[:b]), torch.as_tensor(trans.end[:b]))}
        for kind, (s, e) in pairs.items():
            err = max_abs_errors(gen, out / GENERATOR_FILE, {"z": z, "start": s, "end": e})
            with torch.no_grad():
                amp = float(gen(z, s, e)[1].abs().max())
            res["generator_srvf"][f"{kind}_b{b}"] = err["srvf"]
            res["generator_amplitude_rel"][f"{kind}_b{b}"] = err["amplitude"] / max(amp, 1e-12)
    res["max"] = {k: max(v.values()) for k, v in res.items()}
    res["pass"] = bool(res["max"]["decoder_mm"] <= 1e-4 and res["max"]["generator_srvf"] <= 1e-5)
    return res


def build(out: Path, work: Path, *, seed: int, s2d_epochs: int, s2d_minutes: float, s2d_frame_step: int,
          gan_iters: int, threads: int, command: str, results: Path | None, reuse: bool = False,
          rig: str = RIG, s2d_schedule: str = "cosine", preset: str = PRESET) -> dict:
    """Train (or with ``reuse``, take the checkpoints already in ``work``), export, check, report.

    ``rig`` is ``"ours"`` (what ships), ``"ict"`` or an ARKit-style rig folder (your own models).
    """
    from training.data.synth.presets import cached_preset
    from training.s2d.checkpoint import load_checkpoint

    t0 = time.time()
    torch.set_num_threads(threads)
    work.mkdir(parents=True, exist_ok=True)
    out.mkdir(parents=True, exist_ok=True)
    print(f"[1/5] data: {preset} on rig '{rig}' (seed {seed})", file=sys.stderr)
    data = cached_preset(preset, rig, seed=seed)
    print(f"[2/5] S2D-Dec: {len(data.takes)} takes, {data.num_vertices} vertices", file=sys.stderr)
    s2d = work / "s2d" / "best.pt"
    if not (reuse and s2d.is_file()):
        s2d = train_decoder(data, work, s2d_epochs, s2d_minutes, s2d_frame_step, seed, threads, command, s2d_schedule)
    t_s2d = time.time()
    print("[3/5] Motion3DGAN", file=sys.stderr)
    gan, trans = train_generator(data, work, gan_iters, seed, threads, command, reuse, preset)
    t_gan = time.time()
    print(f"[4/5] export into {out}", file=sys.stderr)
    export_decoder_checkpoint(s2d, out / DECODER_FILE, face=out / FACE_FILE)
    export_generator_checkpoint(gan, out / GENERATOR_FILE,
                                training_data=f"{data.source}, augmented transitions (training.data.augment, seed {seed})")
    write_manifest(out, [GENERATOR_FILE, DECODER_FILE, FACE_FILE])
    for name in (GENERATOR_FILE, DECODER_FILE, FACE_FILE, "manifest.json"):
        (out / name).chmod(0o644)  # atomic writes create 0600 temporaries; the wheel must ship readable files
    print("[5/5] checks", file=sys.stderr)
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(out)
    seq = fm.generate(["neutral", fm.labels[1], fm.labels[3]], seed=0)
    sizes = {p.name: p.stat().st_size for p in sorted(out.iterdir()) if p.is_file()}
    report = {
        "command": command, "reused_checkpoints": reuse, "preset": preset, "rig": str(rig), "seed": seed,
        "training_data": data.source, "num_vertices": data.num_vertices, "labels": fm.labels,
        "s2d_checkpoint_val_mm": float(load_checkpoint(s2d).get("val_mm", float("nan"))),
        "parity": parity(out, s2d, gan, data, trans, seed), "bytes": sizes,
        "sizes_ok": all(sizes[n] <= MAX_MODEL_BYTES for n in (GENERATOR_FILE, DECODER_FILE)),
        "runtime_smoke": {"frames": seq.num_frames, "finite": bool(np.isfinite(seq.vertices).all())},
        "seconds": {"s2d": round(t_s2d - t0, 1), "gan": round(t_gan - t_s2d, 1), "total": round(time.time() - t0, 1)},
        "torch_threads": threads,
    }
    if results is not None:
        results.parent.mkdir(parents=True, exist_ok=True)
        results.write_text(json.dumps(report, indent=1) + "\n")
    return report


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m export.build_default_models", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=REPO / "models")
    ap.add_argument("--work", type=Path, default=None, help="checkpoints (default $FACEMOTION_CACHE/default-models)")
    ap.add_argument("--rig", default=RIG,
                    help="'ours' (the shipped default), 'ict', or an ARKit-style rig folder; not 'ours' needs --out")
    ap.add_argument("--preset", default=PRESET, help="synthetic data set (training.data.synth.presets)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--s2d-epochs", type=int, default=30)
    ap.add_argument("--s2d-minutes", type=float, default=25.0, help="stop S2D training after this many minutes")
    ap.add_argument("--s2d-schedule", choices=("constant", "cosine"), default="cosine",
                    help="S2D learning rate: cosine decay (default) or the paper's constant 1e-3")
    ap.add_argument("--s2d-frame-step", type=int, default=4, help="train S2D on every k-th frame")
    ap.add_argument("--gan-iters", type=int, default=2200)
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--reuse", action="store_true",
                    help="re-export the checkpoints already in --work (train only those missing)")
    ap.add_argument("--quick", action="store_true", help="smoke run into a scratch folder (not models/)")
    args = ap.parse_args(argv)
    command = "python -m export.build_default_models " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    if args.rig != RIG and args.out.resolve() == (REPO / "models").resolve():
        sys.exit("build_default_models: models/ ships only models of our procedural face; "
                 f"give --out DIR for rig {args.rig!r}")
    rig_tag = "" if args.rig == RIG else "-" + "".join(c if c.isalnum() else "_" for c in str(args.rig))[-40:]
    if args.preset != PRESET:
        rig_tag += "-" + args.preset
    work = args.work or _cache() / ("quick" if args.quick else f"seed{args.seed}{rig_tag}")
    if args.quick:
        out = args.out if args.out != REPO / "models" else work / "models"
        report = build(out, work, seed=args.seed, s2d_epochs=1, s2d_minutes=1.0, s2d_frame_step=40, gan_iters=10,
                       threads=args.threads, command=command, results=None, rig=args.rig)
    else:
        results = REPO / "docs" / "results" / "export_parity.json" if args.rig == RIG else args.out / "build.json"
        report = build(args.out, work, seed=args.seed, s2d_epochs=args.s2d_epochs, s2d_minutes=args.s2d_minutes,
                       s2d_frame_step=args.s2d_frame_step, gan_iters=args.gan_iters, threads=args.threads,
                       command=command, results=results, reuse=args.reuse, rig=args.rig,
                       s2d_schedule=args.s2d_schedule, preset=args.preset)
    print(json.dumps({k: report[k] for k in ("parity", "bytes", "sizes_ok", "seconds")}, indent=1))
    if not report["parity"]["pass"] or not report["sizes_ok"]:
        sys.exit("build_default_models: parity or size check failed (see above)")


if __name__ == "__main__":
    main()
