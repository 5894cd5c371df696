"""Train the default models on the ICT-FaceKit face and export them into ``models/``.

    python -m export.build_default_models [--out models] [--rig ict] [--preset coma-emotions] [--seed 0]
        [--s2d-epochs 30] [--s2d-minutes 25] [--s2d-schedule cosine] [--s2d-frame-step 4] [--gan-iters 2200]
        [--threads 1] [--reuse] [--quick]

The one documented way to produce what ships (ICT-FaceKit, ``../shared/data/ict-face``, MIT licence; its
notice ships in the bundle as ``LICENSE-ICT-FaceKit.txt``):

1. ``training.data.synth.presets.cached_preset('coma-emotions', 'ict', seed)``: the synthetic 4D data set
   (12 CoMA labels + six emotions) on the rig, cached in ``$FACEMOTION_CACHE``;
2. S2D-Dec: ``training.s2d.train.train_s2d`` on its frames (cosine learning-rate decay over the epochs or
   the time budget, whichever ends first: it beat the paper's constant rate in the evaluation's Table 4);
3. Motion3DGAN: ``training.data.augment.augment`` (real + geodesic-augmented transitions), then
   ``training.gan.train.train`` (2,200 iterations), 2,200 more of the same loss (:data:`LONGER_BASE`, a
   fresh optimizer), then three fine-tunes of 1,000 with the L1 to the nearest of 8 samples at lr 5e-4, 1e-4
   and 2e-5 (:data:`DIVERSE_STAGES`, ``--gan-diverse-iters``);
4. export (``export.export_decoder`` / ``export.export_generator``), ``face.ply`` (the decoder's template
   neutral, mm); then the other decoder kinds (``export.build_kinds``: ``rig.npz``, ``linear.npz``, and the landmark
   fit ``landmark_fit.npz`` with S2D-Dec's smoothing steps, :mod:`export.landmark_fit`), every
   kind scored on held-out subjects, the most accurate the default; ``manifest.json`` with those numbers;
5. checks: torch vs onnxruntime on random and real inputs at batch 1 and 17, the runtime loading the
   folder, model sizes, the generator's spread per label pair beside the real transitions'
   (:mod:`export.generator_spread`); written to ``docs/results/export_parity.json``.

Checkpoints and intermediate files go to ``$FACEMOTION_CACHE/default-models/`` (``--work``).
``--quick`` is a smoke run (few epochs/iterations) into a scratch folder, never into ``models/``.
``--rig ours`` (the procedural face) builds a bundle for tests, never into ``models/``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime.models import DECODER_FILE, FACE_FILE, GENERATOR_FILE

from .export_decoder import export_decoder_checkpoint
from .export_generator import export_generator_checkpoint
from .generator_spread import generator_spread
from .manifest import write_manifest
from .onnx_export import max_abs_errors

REPO = Path(__file__).resolve().parents[1]
MAX_MODEL_BYTES = 8 * 2**20
#: the wheel's per-part budget (bytes) for what models/ ships; the wheel stays < 20 MB in all
MODEL_BUDGET = {"generator.onnx": 2 * 2**20, "decoder.onnx": 8 * 2**20, "face.ply": 2**20, "rig.npz": 2 * 2**20,
                "linear.npz": 2**17, "landmark_fit.npz": 2 * 2**20, "LICENSE-ICT-FaceKit.txt": 2**12, "manifest.json": 2**18}
MAX_BUNDLE_BYTES = 14 * 2**20
PRESET, RIG = "coma-emotions", "ict"  # what ships in models/
ICT_LICENCE = "LICENSE-ICT-FaceKit.txt"
QUICK_KINDS = {"pca_k": 40, "heldout_subjects": 1, "heldout_step": 12}  # --quick: small held-out set
ICT_SOURCE = ("ICT-FaceKit (USC Institute for Creative Technologies, https://github.com/ICT-VGL/ICT-FaceKit, "
              "MIT licence, see LICENSE-ICT-FaceKit.txt): its neutral, 53 expression shapes and identity modes")


def _cache() -> Path:
    from training.cache import cache_root

    return cache_root("default-models")


def train_decoder(data, work: Path, epochs: int, minutes: float, frame_step: int, seed: int, threads: int,
                  command: str, schedule: str = "cosine") -> Path:
    from training.s2d.train import TrainConfig, train_s2d

    cfg = TrainConfig(out=str(work / "s2d"), epochs=epochs, seed=seed, threads=threads, max_minutes=minutes,
                      frame_step=frame_step, schedule=schedule, train_command=command)
    return train_s2d(data, cfg)


#: issue 14's fine-tunes after the base run: the L1 to the nearest of 8 samples (diverse motions) at these
#: learning rates, each from the previous one (docs/gan.md: the same recipe on held-out subjects)
DIVERSE_STAGES = (5e-4, 1e-4, 2e-5)
#: before them, the base run continued for as many iterations again with the paper's loss (lr 5e-4, seed + 2):
#: on held-out subjects it lifted accuracy at the same diversity (docs/gan.md, v10)
LONGER_BASE = {"lr": 5e-4, "seed_offset": 2}


def train_generator(data, work: Path, iters: int, seed: int, threads: int, command: str,
                    reuse: bool = False, preset: str = PRESET, diverse_iters: int = 1000) -> tuple[Path, object]:
    from training.data.augment import augment
    from training.data.synth.presets import get_preset
    from training.data.transitions import Transitions
    from training.gan.train import TrainConfig, train

    torch.set_num_threads(threads)
    longer = work / "gan-stages" / "longer-base" / "final.pt"
    stages = [work / "gan-stages" / f"diverse{k + 1}" / "final.pt" for k in range(len(DIVERSE_STAGES) if diverse_iters else 0)]
    last = stages[-1] if stages else longer
    if reuse and last.is_file() and (work / "transitions.npz").is_file():
        return last, Transitions.load(work / "transitions.npz")
    if reuse and (work / "gan" / "final.pt").is_file() and (work / "transitions.npz").is_file():
        ckpt, trans = work / "gan" / "final.pt", Transitions.load(work / "transitions.npz")
        trans_path = work / "transitions.npz"
    else:
        trans = augment(data, get_preset(preset).labels, seed=seed)
        trans_path = trans.save(work / "transitions.npz")
        # lr 5e-4, batch 64: the settings docs/gan.md evaluates (the paper's 1e-4 / 128 needs far more iterations
        # than a 2-core CPU gives in reasonable time; see docs/gan.md)
        cfg = TrainConfig(iters=iters, seed=seed, lr=5e-4, batch=64, ckpt_every=max(50, iters // 5))
        ckpt = train(trans_path, work / "gan", cfg, command=command)
    cfg = TrainConfig(iters=iters, seed=seed + LONGER_BASE["seed_offset"], lr=LONGER_BASE["lr"], batch=64,
                      ckpt_every=max(50, iters // 5), init=str(ckpt))
    ckpt = train(trans_path, longer.parent, cfg, command=f"{command} (the base run continued, lr {cfg.lr:g})")
    for k, (lr, path) in enumerate(zip(DIVERSE_STAGES, stages)):
        cfg = TrainConfig(iters=diverse_iters, seed=seed + (k > 0), lr=lr, batch=64, rec_samples=8,
                          ckpt_every=max(50, diverse_iters // 4), init=str(ckpt))
        ckpt = train(trans_path, path.parent, cfg, command=f"{command} (diverse stage {k + 1}, lr {lr:g})")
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
          rig: str = RIG, s2d_schedule: str = "cosine", preset: str = PRESET, kinds: bool = True,
          kinds_options: dict | None = None, kinds_only: bool = False,
          gan_checkpoint: Path | None = None, gan_diverse_iters: int = 1000) -> dict:
    """Train (or with ``reuse``, take the checkpoints already in ``work``), export, check, report.

    ``rig`` is ``"ours"`` (what ships), ``"ict"`` or an ARKit-style rig folder (your own models).
    """
    from training.data.rig_files import ict_folder
    from training.data.synth.presets import cached_preset, get_preset, get_rig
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
    print(f"[3/5] export S2D-Dec into {out}", file=sys.stderr)
    export_decoder_checkpoint(s2d, out / DECODER_FILE, face=out / FACE_FILE)
    files, extra = [DECODER_FILE, FACE_FILE], {}
    rig_obj = get_rig(rig)
    source = ICT_SOURCE if rig == "ict" else f"rig {rig_obj.name!r} ({rig})"
    if rig == "ict":
        shutil.copyfile(ict_folder() / "LICENSE", out / ICT_LICENCE)
        files.append(ICT_LICENCE)
    extra["source"] = {"face": source, "training_data": data.source, "licence": ICT_LICENCE if rig == "ict" else None}
    if kinds:
        print("[3b/5] decoder kinds (linear, rig) and their scores on held-out subjects", file=sys.stderr)
        from facemotion_runtime.models import sha256_file

        from .build_kinds import cached_build_kinds

        key = {"s2d": sha256_file(s2d), "face": sha256_file(out / FACE_FILE), "rig": str(rig), "preset": preset,
               "seed": seed, "options": kinds_options or {}}
        spec, kind_files = cached_build_kinds(out, work / "kinds", key if reuse else None, rig=rig_obj, data=data,
                                              preset=get_preset(preset), source=source, threads=threads, seed=seed,
                                              **(kinds_options or {}))
        files += kind_files
        extra["decoders"] = spec
    t_kinds = time.time()
    if kinds_only:
        return {"decoders": extra.get("decoders"), "files": files}
    print("[4/5] Motion3DGAN", file=sys.stderr)
    if gan_checkpoint is not None:  # a given generator checkpoint (e.g. an earlier gan/last.pt)
        from training.data.transitions import Transitions

        gan, trans = Path(gan_checkpoint), Transitions.load(work / "transitions.npz")
    else:
        gan, trans = train_generator(data, work, gan_iters, seed, threads, command, reuse, preset, gan_diverse_iters)
    t_gan = time.time()
    export_generator_checkpoint(gan, out / GENERATOR_FILE,
                                training_data=f"{data.source}, augmented transitions (training.data.augment, seed {seed})")
    files.insert(0, GENERATOR_FILE)
    write_manifest(out, files, extra)
    for name in (*files, "manifest.json"):
        (out / name).chmod(0o644)  # atomic writes create 0600 temporaries; the wheel must ship readable files
    print("[5/5] checks", file=sys.stderr)
    from facemotion_runtime import FaceMotion

    fm = FaceMotion.load(out)
    seq = fm.generate(["neutral", fm.labels[1], fm.labels[3]], seed=0)
    smoke_kinds = {}
    for kind in fm.bundle.decoder_kinds:
        s = FaceMotion.load(out, decoder=kind).generate(["neutral", fm.labels[1], "neutral"], seed=0)
        smoke_kinds[kind] = {"frames": s.num_frames, "finite": bool(np.isfinite(s.vertices).all()),
                             "blendshapes": None if s.blendshapes is None else list(s.blendshapes.shape)}
    sizes = {n: (out / n).stat().st_size for n in (*files, "manifest.json")}
    report = {
        "command": command, "reused_checkpoints": reuse, "gan_checkpoint": str(gan), "preset": preset, "rig": str(rig), "seed": seed,
        "training_data": data.source, "num_vertices": data.num_vertices, "labels": fm.labels,
        "s2d_checkpoint_val_mm": float(load_checkpoint(s2d).get("val_mm", float("nan"))),
        "parity": parity(out, s2d, gan, data, trans, seed), "bytes": sizes,
        "generator_spread": generator_spread(out / GENERATOR_FILE, trans),
        "sizes_ok": bool(all(v <= MODEL_BUDGET.get(n, MAX_MODEL_BYTES) for n, v in sizes.items())
                         and sum(sizes.values()) <= MAX_BUNDLE_BYTES),
        "budget": MODEL_BUDGET,
        "runtime_smoke": {"frames": seq.num_frames, "finite": bool(np.isfinite(seq.vertices).all()),
                          "default_decoder": fm.bundle.default_decoder, "kinds": smoke_kinds},
        "decoders": extra.get("decoders"), "source": extra["source"],
        "seconds": {"s2d": round(t_s2d - t0, 1), "kinds": round(t_kinds - t_s2d, 1), "gan": round(t_gan - t_kinds, 1), "total": round(time.time() - t0, 1)},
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
                    help="'ict' (the shipped default), 'ours' (the procedural face, for tests) or an ARKit-style "
                         "rig folder; not 'ict' needs --out")
    ap.add_argument("--preset", default=PRESET, help="synthetic data set (training.data.synth.presets)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--s2d-epochs", type=int, default=30)
    ap.add_argument("--s2d-minutes", type=float, default=25.0, help="stop S2D training after this many minutes")
    ap.add_argument("--s2d-schedule", choices=("constant", "cosine"), default="cosine",
                    help="S2D learning rate: cosine decay (default) or the paper's constant 1e-3")
    ap.add_argument("--s2d-frame-step", type=int, default=4, help="train S2D on every k-th frame")
    ap.add_argument("--gan-iters", type=int, default=2200)
    ap.add_argument("--gan-diverse-iters", type=int, default=1000,
                    help="iterations of each of the three diverse fine-tunes after the base run (0: none)")
    ap.add_argument("--threads", type=int, default=1, help="torch threads")
    ap.add_argument("--reuse", action="store_true",
                    help="re-export the checkpoints already in --work (train only those missing)")
    ap.add_argument("--quick", action="store_true", help="smoke run into a scratch folder (not models/)")
    ap.add_argument("--no-kinds", action="store_true", help="ship the s2d decoder only (no rig.npz / linear.npz)")
    ap.add_argument("--gan-checkpoint", type=Path, default=None,
                    help="export this Motion3DGAN checkpoint (e.g. WORK/gan/last.pt) instead of training/reusing final.pt")
    ap.add_argument("--kinds-only", action="store_true",
                    help="stop after S2D-Dec and the decoder kinds (scores cached in --work for a later --reuse)")
    args = ap.parse_args(argv)
    command = "python -m export.build_default_models " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:]))
    if (args.rig != RIG or args.preset != PRESET) and args.out.resolve() == (REPO / "models").resolve():
        sys.exit(f"build_default_models: models/ ships only the {RIG!r} face with preset {PRESET!r}; "
                 f"give --out DIR for rig {args.rig!r} / preset {args.preset!r}")
    # work folders: seed0 (procedural, coma-like: the earlier default), seed0-<rig>[-<preset>] otherwise
    rig_tag = "" if args.rig == "ours" else "-" + "".join(c if c.isalnum() else "_" for c in str(args.rig))[-40:]
    if args.preset != "coma-like":
        rig_tag += "-" + args.preset
    work = args.work or _cache() / ("quick" if args.quick else f"seed{args.seed}{rig_tag}")
    if args.quick:
        out = args.out if args.out != REPO / "models" else work / "models"
        report = build(out, work, seed=args.seed, s2d_epochs=1, s2d_minutes=1.0, s2d_frame_step=40, gan_iters=10, gan_diverse_iters=2,
                       threads=args.threads, command=command, results=None, rig=args.rig, preset=args.preset,
                       kinds=not args.no_kinds, kinds_options=QUICK_KINDS)
    else:
        results = REPO / "docs" / "results" / "export_parity.json" if args.rig == RIG else args.out / "build.json"
        report = build(args.out, work, seed=args.seed, s2d_epochs=args.s2d_epochs, s2d_minutes=args.s2d_minutes,
                       s2d_frame_step=args.s2d_frame_step, gan_iters=args.gan_iters, threads=args.threads,
                       gan_diverse_iters=args.gan_diverse_iters,
                       command=command, results=results, reuse=args.reuse, rig=args.rig,
                       s2d_schedule=args.s2d_schedule, preset=args.preset, kinds=not args.no_kinds,
                       kinds_only=args.kinds_only, gan_checkpoint=args.gan_checkpoint)
        if args.kinds_only:
            print(json.dumps({"default": report["decoders"]["default"], "files": report["files"]}))
            return
    print(json.dumps({k: report[k] for k in ("parity", "bytes", "sizes_ok", "seconds")}, indent=1))
    if not report["parity"]["pass"] or not report["sizes_ok"]:
        sys.exit("build_default_models: parity or size check failed (see above)")


if __name__ == "__main__":
    main()
