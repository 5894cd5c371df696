"""The ``facemotion`` command line.

    facemotion labels [--models DIR]
    facemotion info [--models DIR]
    facemotion generate --sequence neutral,bareteeth,eyebrow --out OUT [--mesh M] [--units mm] [--models DIR]
                        [--seed N] [--frames F] [--fps R] [--threads T] [--format obj|ply] [--preview P.gif|P.png]
    facemotion transfer --source TRACK.npz|FOLDER --out OUT [--mesh M] [--source-units mm] [--fps R]
    facemotion fit --mesh my_head.obj [--landmarks LM.json] [--units mm] --out my_head.fit.npz

``--mesh`` of generate/transfer is a mesh in the model topology or a fitted face (``.fit.npz``, any
topology: outputs are then in that mesh's own vertices and faces).

``OUT`` is a ``.glb``, a ``.npz`` or a folder of per-frame meshes (``--format``, default obj). Every
user error (:class:`~facemotion_runtime.errors.FaceMotionError`) prints one line on stderr and exits with
status 2; outputs are written atomically, so a failed run leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .errors import FaceMotionError, InputError

EXIT_USER_ERROR = 2
PREVIEW_FPS = 15.0  # GIF frame rate at most (a GIF's delays are in 10 ms steps; browsers floor short ones)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--models", type=Path, default=None, help="models folder (default: the bundled models)")
    p.add_argument("--threads", type=int, default=None, help="onnxruntime threads (default: usable CPUs)")


def _output(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output .glb, .npz, or a folder of frames")
    p.add_argument("--format", choices=["obj", "ply"], default=None, help="frame format for a folder output")
    p.add_argument("--mesh", type=Path, default=None, help="neutral mesh (.obj/.ply) in the model topology, or a fitted face "
                   "(.fit.npz from facemotion fit) of any topology")
    p.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="units of --mesh (default mm)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--preview", type=Path, default=None, help="also render a preview: .gif or .png sheet")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="facemotion", description="4D facial expression generation (ONNX).")
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("labels", help="list the expression labels")
    _common(p)
    p = sub.add_parser("info", help="models, manifest, topology and integrity")
    _common(p)
    p = sub.add_parser("generate", help="animate a face through a label sequence")
    _common(p)
    _output(p)
    p.add_argument("--sequence", required=True, help="comma-separated labels, e.g. neutral,bareteeth,eyebrow")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=30, help="frames per transition (default 30)")
    p = sub.add_parser("transfer", help="carry a landmark track onto a face")
    _common(p)
    _output(p)
    p.add_argument("--source", type=Path, required=True, help="track .npz or folder of source frames")
    p.add_argument("--source-units", choices=["mm", "cm", "m"], default="mm")
    p.add_argument("--no-align", action="store_true", help="do not rotate the source onto the target")
    p = sub.add_parser("fit", help="fit the bundled face to your own mesh (any topology) for animating it")
    _common(p)
    p.add_argument("--mesh", type=Path, required=True, help="your neutral head/face mesh (.obj/.ply)")
    p.add_argument("--landmarks", type=Path, default=None,
                   help="68 Multi-PIE landmarks: vertex indices or x y z points (.json/.npy/.txt)")
    p.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="units of --mesh (default mm)")
    p.add_argument("--out", type=Path, required=True, help="the fitted face to write (.fit.npz)")
    return ap


def _info(models: Path | None) -> None:
    from .models import MANIFEST, file_status, find_models_dir, read_manifest

    directory = find_models_dir(models)
    manifest = read_manifest(directory)
    print(f"models: {directory.resolve()}")
    print(f"manifest: {MANIFEST} format {manifest['format_version']}")
    bad = []
    for name, entry in sorted(manifest["files"].items()):
        status = file_status(directory, name, entry)
        bad += [name] if status != "ok" else []
        print(f"  {name:16s} {entry.get('kind', '?'):9s} {entry.get('bytes', 0):>10,d} B  "
              f"sha256 {entry.get('sha256', '')[:16]}  {status}")
    if bad:
        raise FaceMotionError(f"model files failed verification: {', '.join(bad)}; reinstall or rebuild the models")
    from .models import ModelBundle

    b = ModelBundle(directory)
    dc, gc = b.decoder_contract, b.generator_contract
    print(f"topology: {dc.num_vertices} vertices, {len(b.face.faces)} triangles, hash {dc.topology_hash}, "
          f"{len(dc.landmarks)} landmarks")
    print(f"generator: {len(gc.labels)} labels, {gc.frames} frames, latent {gc.latent_dim}")
    print(f"labels: {', '.join(gc.labels)}")
    print(f"trained on: generator {gc.training_data!r}; decoder {dc.training_data!r}")


def _preview(seq, path: Path) -> None:
    from . import preview

    suffix = path.suffix.lower()
    if suffix == ".gif":
        step = max(1, int(np.ceil(seq.fps / PREVIEW_FPS)))  # every step-th frame: plays in real time
        preview.save_gif(seq.vertices[::step], seq.faces, path, fps=seq.fps / step)
    elif suffix == ".png":
        preview.contact_sheet(seq.vertices, seq.faces, path, labels=seq.labels)
    else:
        raise InputError(f"--preview {path}: use a .gif (animation) or .png (contact sheet) path")


def _check_preview(path: Path | None) -> None:
    if path is not None and path.suffix.lower() not in (".gif", ".png"):
        raise InputError(f"--preview {path}: use a .gif (animation) or .png (contact sheet) path")


def _fit(fm, args: argparse.Namespace) -> None:
    import warnings

    from .fitted import SUFFIX

    if not str(args.out).lower().endswith(".npz"):
        raise InputError(f"--out {args.out}: a fitted face is written as {SUFFIX} (e.g. my_head{SUFFIX})")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fitted = fm.fit(args.mesh, args.landmarks, units=args.units, progress=True)
    for w in caught:
        print(f"facemotion: warning: {w.message}", file=sys.stderr)
    fitted.save(args.out)
    r = fitted.report
    print(f"fitted {fitted.num_vertices} vertices ({r['alignment']} alignment) in {r['fit_seconds']:.1f} s; "
          f"mesh to fitted face: mean {r['mesh_to_template_mm']['mean']:.2f} mm, "
          f"p95 {r['mesh_to_template_mm']['p95']:.2f} mm", file=sys.stderr)


def run(args: argparse.Namespace) -> None:
    from .api import FaceMotion

    if args.command == "info":
        return _info(args.models)
    fm = FaceMotion.load(args.models, threads=args.threads)
    if args.command == "fit":
        _fit(fm, args)
        print(f"wrote {args.out}", file=sys.stderr)
        return
    if args.command == "labels":
        print("\n".join(fm.labels))
        return
    _check_preview(args.preview)
    if args.command == "generate":
        labels = [s.strip() for s in args.sequence.split(",") if s.strip()]
        kw = dict(mesh=args.mesh, units=args.units, seed=args.seed, frames=args.frames, fps=args.fps)
        if args.preview is None:  # streamed, chunk by chunk
            fm.generate_to(args.out, labels, format=args.format, progress=True, **kw)
        else:
            seq = fm.generate(labels, **kw)
            seq.save(args.out, format=args.format)
            _preview(seq, args.preview)
    else:
        from .tracks import read_track

        track, neutral = read_track(args.source, fm.landmark_indices)
        seq = fm.transfer(track, mesh=args.mesh, units=args.units, source_neutral=neutral,
                          source_units=args.source_units, align=not args.no_align, fps=args.fps)
        seq.save(args.out, format=args.format)
        if args.preview is not None:
            _preview(seq, args.preview)
    print(f"wrote {args.out}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``facemotion``; returns (and exits with) the status code."""
    args = parser().parse_args(argv)
    try:
        run(args)
    except FaceMotionError as exc:
        print(f"facemotion: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
    except KeyboardInterrupt:
        print("facemotion: interrupted", file=sys.stderr)
        raise SystemExit(130) from None
    except BrokenPipeError:  # e.g. `facemotion info | head`
        sys.stderr.close()
        raise SystemExit(0) from None
    return 0
