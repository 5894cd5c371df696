"""The one output layer: output formats by name, each a chunk writer, opened from a path and a format.

Every output (``Sequence.save``, ``FaceMotion.generate_to`` / ``transfer_to``, the CLI's ``--out`` and
``--preview``) is written by a writer from :data:`FORMATS`; the format is chosen here alone
(:func:`resolve_format`) and an unknown one gets one message (:func:`unknown_format`).

The protocol (:mod:`~facemotion_runtime.writers.base`)::

    with open_writer(path, format=None, info=SequenceInfo(...), overwrite=False) as w:
        for chunk in chunks:          # consecutive Sequence chunks
            w.add(chunk)
    # committed atomically on exit; an exception inside the block leaves nothing behind

A format is registered with :func:`register_format` (name, writer class or ``"module:Class"`` inside this
package, the path suffixes it writes, whether a path's suffix alone selects it (``infer``), whether it is a
folder). Several formats may write one suffix (e.g. a second ``.glb`` layout): one of them is inferred
from the suffix, the others are asked for by ``format=``. Built in:

- ``npz`` (``x.npz``): :class:`~.npz.NpzWriter`, the ``Sequence.save`` layout, streamed;
- ``glb`` (``x.glb``): :class:`~.arkit.CompactGlbChunkWriter`, binary glTF with a morph-target basis
  (largest per-vertex error <= 0.05 mm) plus a weights animation; ``glb-frames``: one target per frame;
- ``arkit-glb`` (``x.glb``): :class:`~.arkit.ArkitGlbChunkWriter`, the face's 52 ARKit shapes + weights;
- ``json`` / ``csv``: ARKit weights as JSON or a Live Link Face take (:mod:`~.arkit`);
- ``obj`` / ``ply`` (a folder, no suffix): :class:`~.frames.FrameFolderWriter`, ``frame_00000.obj`` ...;
- ``gif`` / ``png``: :class:`~.previews.GifWriter` / :class:`~.previews.SheetWriter`, previews (``[viz]``).

``.gltf`` (JSON glTF) is refused with a pointer to ``.glb``: the binary form is one self-contained
file, which is what we write. Output targets are checked before any work (:func:`check_target`); see
``docs/reliability.md`` ("Output targets") for the classes of bad target and what each gets.
"""

from __future__ import annotations

import contextlib
import importlib
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from .._atomic import absolute
from ..errors import OutputError
from .base import ChunkWriter, SequenceInfo

__all__ = ["FORMATS", "ChunkWriter", "Format", "SequenceInfo", "check_target", "open_writer",
           "progress_bar", "register_format", "resolve_format", "unknown_format", "write_chunks"]

DEFAULT_FOLDER_FORMAT = "obj"  # a path without a suffix is a folder of OBJ frames


@dataclass(frozen=True)
class Format:
    """A registered output format."""

    name: str
    writer: type[ChunkWriter] | str  # a class, or "module:Class" relative to this package
    suffixes: tuple[str, ...] = ()  # path suffixes it writes ('.npz'); none for folder formats
    folder: bool = False
    summary: str = ""
    infer: bool = True  # a path with one of ``suffixes`` selects this format when none is asked for

    def load(self) -> type[ChunkWriter]:
        if isinstance(self.writer, str):
            module, _, name = self.writer.partition(":")
            return getattr(importlib.import_module(module, __name__), name)
        return self.writer


FORMATS: dict[str, Format] = {}
#: formats we refuse on purpose, with the message that says what to do instead
REFUSED = {"gltf": "glTF JSON (.gltf) is not written; name a .glb path: binary glTF, one self-contained file"}
_REFUSED_SUFFIXES = {".gltf": "gltf"}


def register_format(name: str, writer: type[ChunkWriter] | str, *, suffixes: Iterable[str] = (),
                    folder: bool = False, summary: str = "", infer: bool = True) -> Format:
    """Add (or replace) the output format ``name`` writing paths with ``suffixes``; with ``infer`` (the
    default) those suffixes select it when no format is asked for."""
    fmt = Format(name.lower(), writer, tuple(s.lower() for s in suffixes), folder, summary, infer)
    FORMATS[fmt.name] = fmt
    return fmt


register_format("npz", ".npz:NpzWriter", suffixes=[".npz"], summary="one .npz (Sequence.load reads it)")
register_format("glb", ".arkit:CompactGlbChunkWriter", suffixes=[".glb"],
                summary="binary glTF: a morph-target basis (<= 0.05 mm) and a weights animation")
register_format("glb-frames", ".glb:GlbChunkWriter", suffixes=[".glb"], infer=False,
                summary="binary glTF, one morph target per frame")
register_format("arkit-glb", ".arkit:ArkitGlbChunkWriter", suffixes=[".glb"], infer=False,
                summary="binary glTF: the face's 52 ARKit shapes driven by the solved weights")
register_format("json", ".arkit:ArkitJsonChunkWriter", suffixes=[".json"], summary="ARKit weights (JSON)")
register_format("csv", ".arkit:ArkitCsvChunkWriter", suffixes=[".csv"], summary="ARKit weights (Live Link Face CSV)")
register_format("obj", ".frames:ObjFolderWriter", folder=True, summary="a folder of OBJ frames")
register_format("ply", ".frames:PlyFolderWriter", folder=True, summary="a folder of PLY frames")
register_format("gif", ".previews:GifWriter", suffixes=[".gif"], summary="an animated GIF preview")
register_format("png", ".previews:SheetWriter", suffixes=[".png"], summary="a PNG contact sheet")


def _by_suffix() -> dict[str, str]:
    """The format a suffix selects (formats registered with ``infer``)."""
    return {s: f.name for f in FORMATS.values() if f.infer for s in f.suffixes}


def describe_formats() -> str:
    """The formats in words, for messages: '.npz, .glb, ..., or a folder with format obj/ply'."""
    files = list(dict.fromkeys(s for f in FORMATS.values() if not f.folder for s in f.suffixes))
    folders = [f.name for f in FORMATS.values() if f.folder]
    return f"{', '.join(files)}, or a folder with format {'/'.join(folders)}"


def unknown_format(name: str) -> OutputError:
    """The one error for an output format that is not registered."""
    return OutputError(f"unknown output format '{name}'; use {describe_formats()}")


def resolve_format(path: str | os.PathLike, format: str | None = None) -> Format:
    """The format of an output: ``format`` if given, else the path's suffix (none: a folder of OBJ frames).

    A path whose suffix belongs to another format and not to ``format`` is refused (e.g. npz written
    to ``x.glb``).
    """
    suffix = absolute(path).suffix.lower()
    by_suffix = _by_suffix()
    name = (format or "").strip().lower().lstrip(".")
    if not name:
        if suffix in _REFUSED_SUFFIXES:
            raise OutputError(REFUSED[_REFUSED_SUFFIXES[suffix]])
        name = by_suffix.get(suffix, suffix.lstrip(".")) if suffix else DEFAULT_FOLDER_FORMAT
    if name in REFUSED:
        raise OutputError(REFUSED[name])
    if name not in FORMATS:
        raise unknown_format(name)
    if suffix in _REFUSED_SUFFIXES:
        raise OutputError(REFUSED[_REFUSED_SUFFIXES[suffix]])
    other = by_suffix.get(suffix)
    if other is not None and suffix not in FORMATS[name].suffixes:
        raise OutputError(f"output {path} has the suffix of format {other} but format {name} was asked; "
                          f"make them agree (e.g. {Path(path).with_suffix(FORMATS[name].suffixes[0]).name})"
                          if FORMATS[name].suffixes else
                          f"output {path} has the suffix of format {other} but format {name} is a folder; "
                          f"name the folder without a file suffix")
    return FORMATS[name]


def _protected(target: Path) -> bool:
    """The current folder, the home folder, or a folder above either."""
    try:
        here, home = absolute(Path.cwd()), absolute(Path.home())
    except (OSError, RuntimeError):
        return False
    return any(target == p or target in p.parents for p in (here, home))


def check_target(path: str | os.PathLike, format: str | None = None, *, overwrite: bool = False) -> Format:
    """Check an output target before any work; returns its format. Creates nothing.

    Refused with :class:`OutputError`: an unknown format; the current or home folder or one above them;
    a path under a file or under a folder that is not writable; an existing folder for a one-file format;
    an existing file for a folder format; a non-empty folder that is not a previous output of ours
    (unless ``overwrite``).
    """
    target = absolute(path)
    if not target.name or _protected(target):
        raise OutputError(f"output {path} is the current folder, the home folder or one above them; "
                          f"name a new file or folder inside it (e.g. {Path(path) / 'frames'})")
    fmt = resolve_format(path, format)
    ancestor = target.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(f"cannot create output folder {target.parent}: {ancestor} is a file; "
                          "choose a writable path")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise OutputError(f"output folder {ancestor} is not writable; choose a writable path")
    fmt.load().check_target(target, overwrite)
    return fmt


def open_writer(path: str | os.PathLike, format: str | None = None, *, info: SequenceInfo,
                overwrite: bool = False) -> ChunkWriter:
    """Open the writer of ``format`` (or the one the path's suffix names) on ``path``.

    Checks the target (:func:`check_target`) and the sizes the format allows before returning.
    """
    fmt = check_target(path, format, overwrite=overwrite)
    return fmt.load()(path, info, overwrite=overwrite)


def progress_bar(total: int | None, enabled: bool, desc: str):
    """A tqdm bar on stderr if tqdm is installed and ``enabled``, else a no-op with ``update``/``close``."""
    if enabled:
        try:
            from tqdm import tqdm

            return tqdm(total=total, desc=desc, unit="frame", leave=False)
        except ImportError:
            pass

    class _Null:
        def update(self, n: int = 1) -> None: ...

        def close(self) -> None: ...

    return _Null()


Target = tuple[str | os.PathLike, str | None]  # (path, format or None)


def write_chunks(chunks: Iterable, targets: Iterable[Target], *, info: SequenceInfo, overwrite: bool = False,
                 progress: bool = False) -> list[Path]:
    """Write consecutive chunks to every target at once; returns their paths.

    All targets are checked before the first one is opened and before ``chunks`` is first iterated (so
    a lazy iterator does its work only once every output is known to be writable). Later targets commit
    first (a preview renders before the main output is put in place); a failure aborts every target
    not yet committed.
    """
    targets = list(targets)
    for path, fmt in targets:
        check_target(path, fmt, overwrite=overwrite)
    with contextlib.ExitStack() as stack:
        writers = [stack.enter_context(open_writer(p, f, info=info, overwrite=overwrite)) for p, f in targets]
        bar = progress_bar(info.frames, progress, f"writing {Path(targets[0][0]).name}" if targets else "")
        stack.callback(bar.close)  # closed before the writers commit
        for chunk in chunks:
            for w in writers:
                w.add(chunk)
            bar.update(chunk.num_frames)
            del chunk  # not held while the next chunk is made (streaming memory: one chunk)
    return [w.path for w in writers]
