"""The ``facemotion`` command line.

    facemotion labels [--models DIR]
    facemotion info [--models DIR]
    facemotion generate --sequence neutral,bareteeth,eyebrow --out OUT [--mesh M] [--units mm] [--models DIR]
                        [--seed N] [--frames F] [--fps R] [--threads T] [--format obj|ply] [--preview P.gif|P.png]
                        [--overwrite]
    facemotion transfer --source TRACK.npz|FOLDER --out OUT [--mesh M] [--source-units mm] [--fps R]
    facemotion retarget --character AVATAR.glb (--sequence LABELS | --weights W.json|W.csv) --out OUT.glb
    facemotion fit --mesh my_head.obj [--landmarks LM.json] [--units mm] --out my_head.fit.npz
    facemotion web --out site/ [--models DIR] [--decoder linear|rig] [--serve] [--port 8000]

``--mesh`` of generate/transfer is a mesh in the model topology or a fitted face (``.fit.npz``, any
topology: outputs are then in that mesh's own vertices and faces).

``OUT`` is a ``.glb``, a ``.npz`` or a folder of per-frame meshes (``--format``, default obj); the
frames stream to it chunk by chunk, and to the ``--preview`` at the same time (it keeps a bounded
subsample). Every output target is checked before the work starts; a non-empty folder that is not a
previous frame output is replaced only with ``--overwrite``. Every user error
(:class:`~facemotion_runtime.errors.FaceMotionError`) prints one line on stderr and exits with status 2;
outputs are written atomically, so a failed, interrupted (Ctrl-C: status 130) or terminated (SIGTERM:
status 143) run leaves nothing half-written. The models and numpy load only for commands that use them.
"""

from __future__ import annotations

import argparse
import signal
import sys
import warnings
from pathlib import Path

from .errors import FaceMotionError, InputError, ModelError

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED, EXIT_TERMINATED = 130, 143  # 128 + SIGINT, 128 + SIGTERM


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--models", type=Path, default=None, help="models folder (default: the bundled models)")
    p.add_argument("--threads", type=int, default=None, help="decoder runs at once, one CPU thread each (default: usable CPUs)")
    p.add_argument("--decoder", choices=["s2d", "linear", "rig"], default=None,
                   help="decoder kind of the bundle (default: the one its build measured most accurate)")


def _output(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", type=Path, required=True, help="output .glb, .npz, or a folder of frames")
    p.add_argument("--format", default=None,
                   help="output format when the suffix does not say it: obj|ply (a frame folder), glb-frames "
                        "(one morph target per frame), arkit-glb (the 52 ARKit shapes + weights); the suffix "
                        "picks .glb (compact), .npz, .json/.csv (ARKit weights)")
    p.add_argument("--mesh", type=Path, default=None, help="neutral mesh (.obj/.ply) in the model topology, or a "
                   "fitted face (.fit.npz from facemotion fit) of any topology")
    p.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="units of --mesh (default mm)")
    p.add_argument("--fps", type=float, default=30.0)
    p.add_argument("--preview", type=Path, default=None, help="also render a preview: .gif or .png sheet")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing non-empty folder that is not a previous frame output")


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line usage error (``facemotion: error: ...``, exit 2), like every other error."""

    def error(self, message: str):
        print(f"facemotion: error: {' '.join(message.split())} (see {self.prog} --help)", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR)


def parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="facemotion", description="4D facial expression generation (ONNX).")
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
    p.add_argument("--variety", type=float, default=1.0,
                   help="0..1: how far motions range around each label pair's typical one (default 1)")
    p.add_argument("--frames", type=int, default=30, help="frames per transition (default 30)")
    p = sub.add_parser("transfer", help="carry a landmark track onto a face")
    _common(p)
    _output(p)
    p.add_argument("--source", type=Path, required=True, help="track .npz or folder of source frames")
    p.add_argument("--source-units", choices=["mm", "cm", "m"], default="mm")
    p.add_argument("--no-align", action="store_true", help="do not rotate the source onto the target")
    _retarget_parser(sub)
    p = sub.add_parser("fit", help="fit the bundled face to your own mesh (any topology) for animating it")
    _common(p)
    p.add_argument("--mesh", type=Path, required=True, help="your neutral head/face mesh (.obj/.ply)")
    p.add_argument("--landmarks", type=Path, default=None,
                   help="68 Multi-PIE landmarks: vertex indices or x y z points (.json/.npy/.txt)")
    p.add_argument("--units", choices=["mm", "cm", "m"], default="mm", help="units of --mesh (default mm)")
    p.add_argument("--out", type=Path, required=True, help="the fitted face to write (.fit.npz)")
    _web_parser(sub)
    return ap


def _web_parser(sub) -> None:
    p = sub.add_parser("web", help="build the web page (models + onnxruntime-web + three.js) into a folder")
    p.add_argument("--out", type=Path, required=True, help="the site folder to write")
    p.add_argument("--models", type=Path, default=None, help="models folder (default: the bundled models)")
    p.add_argument("--decoder", choices=["linear", "rig"], default=None,
                   help="decoder kind the page runs (default: the bundle's)")
    p.add_argument("--sources", type=Path, default=None, help="the page's sources (default: the checkout's web/)")
    p.add_argument("--serve", action="store_true", help="then serve it (cross-origin isolation headers)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=8000)


def _web(args: argparse.Namespace) -> None:
    from .web_serve import serve
    from .web_site import build_site

    build_site(args.out, args.models, decoder=args.decoder, sources=args.sources)
    print(f"wrote {args.out}", file=sys.stderr)
    if args.serve:
        serve(args.out, args.host, args.port)


def _retarget_parser(sub) -> None:
    p = sub.add_parser("retarget", help="animate a character's ARKit morph targets (.glb in, .glb out)")
    _common(p)
    p.add_argument("--character", type=Path, required=True, help="character .glb/.gltf with ARKit-named targets")
    p.add_argument("--out", type=Path, required=True, help="output .glb")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sequence", help="comma-separated labels, e.g. neutral,high_smile,mouth_open,neutral")
    src.add_argument("--weights", type=Path, help="ARKit weights: a facemotion .json or a Live Link Face .csv")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--variety", type=float, default=1.0,
                   help="0..1: how far motions range around each label pair's typical one (default 1)")
    p.add_argument("--frames", type=int, default=30, help="frames per transition (default 30)")
    p.add_argument("--fps", type=float, default=None, help="frame rate (default 30, or the weights file's)")
    p.add_argument("--name", default="facemotion", help="name of the added animation")


def _retarget(args: argparse.Namespace) -> None:
    import numpy as np

    from .retarget import retarget_glb

    if args.weights is not None:
        from .arkit_files import read_arkit_csv, read_arkit_json

        if args.weights.suffix.lower() == ".csv":
            weights, times = read_arkit_csv(args.weights)
            fps = args.fps or (round(1.0 / float(np.median(np.diff(times))), 3) if len(times) > 1 else 30.0)
        else:
            weights, file_fps = read_arkit_json(args.weights)
            fps = args.fps or file_fps
    else:
        from .api import FaceMotion

        fm = FaceMotion.load(args.models, threads=args.threads, decoder=args.decoder)
        fm.variety = args.variety
        labels = [s.strip() for s in args.sequence.split(",") if s.strip()]
        seq = fm.generate(labels, seed=args.seed, frames=args.frames, fps=args.fps or 30.0)
        weights, fps = getattr(seq, "blendshapes", None), seq.fps
        if weights is None:
            raise FaceMotionError("these models do not solve ARKit weights; use models with ARKit shapes "
                                  "or pass --weights W.json")
    report = retarget_glb(args.character, weights, fps, args.out, name=args.name)
    print(report.summary(), file=sys.stderr)


def _info(models: Path | None, threads: int | None) -> None:
    """Print the models folder after the checks ``generate`` runs (files, contracts, sessions)."""
    from .manifest import MANIFEST
    from .models import REQUIRED, ModelBundle, file_status, find_models_dir, read_manifest

    directory = find_models_dir(models)
    manifest = read_manifest(directory, REQUIRED)
    files = manifest["files"]
    status = {name: file_status(directory, name, entry) for name, entry in sorted(files.items())}
    print(f"models: {directory.resolve()}")
    print(f"manifest: {MANIFEST} format {manifest['format_version']}")
    for name, entry in sorted(files.items()):
        print(f"  {name:16s} {entry.get('kind', '?'):9s} {entry['bytes']:>10,d} B  "
              f"sha256 {entry['sha256'][:16]}  {status[name]}")
    bad = [f"{name} {s}" for name, s in status.items() if s != "ok"]
    if bad:
        raise ModelError(f"model files failed verification: {', '.join(bad)}; reinstall or rebuild the models")
    b = ModelBundle(directory, threads=threads).open()  # contracts, face, sessions: what generate checks
    dc, gc = b.decoder_contract, b.generator_contract
    print(f"topology: {dc.num_vertices} vertices, {len(b.face.faces)} triangles, hash {dc.topology_hash}, "
          f"{len(dc.landmarks)} landmarks")
    print(f"generator: {len(gc.labels)} labels, {gc.frames} frames, latent {gc.latent_dim}")
    print(f"labels: {', '.join(gc.labels)}")
    print(f"trained on: generator {gc.training_data!r}; decoder {dc.training_data!r}")


def _check_outputs(args: argparse.Namespace) -> list[tuple[Path, str | None]]:
    """Every output target (``--out``, ``--preview``) and the frame rate, checked before any work."""
    from .limits import check_fps
    from .writers import check_target

    if args.preview is not None and args.preview.suffix.lower() not in (".gif", ".png"):
        raise InputError(f"--preview {args.preview}: use a .gif (animation) or .png (contact sheet) path")
    check_fps(args.fps)
    targets = [(args.out, args.format)] + ([(args.preview, None)] if args.preview is not None else [])
    for path, fmt in targets:
        check_target(path, fmt, overwrite=args.overwrite)
    return targets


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
    if args.command == "info":
        return _info(args.models, args.threads)
    if args.command == "retarget":
        return _retarget(args)
    if args.command == "web":
        return _web(args)
    if args.command in ("generate", "transfer"):
        _check_outputs(args)
    from .api import FaceMotion

    fm = FaceMotion.load(args.models, threads=args.threads, decoder=args.decoder)
    if args.command == "fit":
        _fit(fm, args)
        print(f"wrote {args.out}", file=sys.stderr)
        return
    if args.command == "labels":
        print("\n".join(fm.labels))
        return
    fm.bundle.open()  # check both sessions against their contracts before any work (as `info` does)
    out = dict(format=args.format, also=[args.preview] if args.preview is not None else [],
               overwrite=args.overwrite, mesh=args.mesh, units=args.units, fps=args.fps,
               progress=sys.stderr.isatty())
    if args.command == "generate":
        labels = [s.strip() for s in args.sequence.split(",") if s.strip()]
        fm.variety = args.variety
        fm.generate_to(args.out, labels, seed=args.seed, frames=args.frames, **out)
    else:
        from .tracks import read_track

        track, neutral = read_track(args.source, fm.landmark_indices)
        fm.transfer_to(args.out, track, source_neutral=neutral, source_units=args.source_units,
                       align=not args.no_align, **out)
    print(f"wrote {args.out}" + (f" and {args.preview}" if args.preview is not None else ""), file=sys.stderr)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised like Ctrl-C so that every writer aborts and removes its temporaries."""


def _terminate(signum, frame) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second SIGTERM must not interrupt the clean-up
    raise Terminated()


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``facemotion``; returns (and exits with) the status code."""
    args = parser().parse_args(argv)
    try:
        previous = signal.signal(signal.SIGTERM, _terminate)
    except ValueError:  # not the main thread: leave signals alone
        previous = None
    try:
        with warnings.catch_warnings():  # numpy/trimesh warnings would break the one-line contract
            warnings.simplefilter("ignore")
            run(args)
    except FaceMotionError as exc:
        print(f"facemotion: error: {exc}", file=sys.stderr)
        raise SystemExit(EXIT_USER_ERROR) from None
    except Terminated:
        print("facemotion: terminated", file=sys.stderr)
        raise SystemExit(EXIT_TERMINATED) from None
    except KeyboardInterrupt:
        print("facemotion: interrupted", file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
    except BrokenPipeError:  # e.g. `facemotion info | head`
        sys.stderr.close()
        raise SystemExit(0) from None
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0
