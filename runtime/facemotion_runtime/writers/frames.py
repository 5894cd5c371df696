"""The ``obj`` and ``ply`` formats: a folder of per-frame meshes, ``frame_00000.obj`` ... (with the
mesh's texture coordinates, ``info.uv``, where it has them).

The frames go into a hidden temporary folder beside the target; at commit a marker file
(:data:`MARKER`, JSON: writer, format, frames, fps, units) is added and the folder takes the target's
place in one step (:func:`~facemotion_runtime._atomic.replace_dir`). An existing folder is replaced only
if it is empty or a previous output of ours (the marker and our frame files, nothing else), or with
``overwrite``; anything else is refused before the work, so a folder output never deletes what it did
not write.
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import ClassVar

from .._atomic import AtomicDir
from ..errors import OutputError
from ..mesh_io import write_mesh
from .base import ChunkWriter, SequenceInfo

MARKER = ".facemotion-frames.json"
_OURS = re.compile(r"frame_\d{5,}\.(obj|ply)")


def foreign_entries(folder: Path) -> list[str]:
    """Entries of ``folder`` that a previous frame output of ours would not hold (all, without the marker)."""
    names = sorted(os.listdir(folder))
    if not names:
        return []
    if MARKER not in names:
        return names
    return [n for n in names if n != MARKER and not _OURS.fullmatch(n)]


def check_replaceable(folder: Path, overwrite: bool) -> None:
    """Refuse (:class:`OutputError`) to replace a folder that holds entries we did not write."""
    if not folder.is_dir():
        raise OutputError(f"{folder} is a file, not a folder; frame outputs are folders: name a new folder "
                          "(the file is left as it is)")
    if overwrite:
        return
    foreign = foreign_entries(folder)
    if foreign:
        shown = ", ".join(foreign[:3]) + (f" and {len(foreign) - 3} more" if len(foreign) > 3 else "")
        raise OutputError(f"output folder {folder} is not empty and not a facemotion frame folder "
                          f"(it holds {shown}); choose a new or empty folder, or replace it with "
                          "--overwrite (API: overwrite=True)")


class FrameFolderWriter(ChunkWriter):
    """Stream chunks into a folder of per-frame meshes (:attr:`suffix` '.obj' or '.ply')."""

    folder: ClassVar[bool] = True
    suffix: ClassVar[str] = ".obj"

    @classmethod
    def check_target(cls, path: Path, overwrite: bool) -> None:
        if os.path.lexists(path):
            check_replaceable(path, overwrite)

    def __init__(self, path, info: SequenceInfo, *, overwrite: bool = False) -> None:
        super().__init__(path, info, overwrite=overwrite)
        self._dir = AtomicDir(path, may_replace=lambda p: check_replaceable(p, self.overwrite), last=MARKER)

    def _add(self, chunk) -> None:
        t = self.frames_written
        uv = {} if self.info.uv is None else {"uv": self.info.uv}
        for v in chunk.vertices:
            write_mesh(self._dir.tmp / f"frame_{t:05d}{self.suffix}", v, chunk.faces, **uv)
            t += 1

    def _commit(self) -> None:
        info = self.info
        (self._dir.tmp / MARKER).write_text(json.dumps({
            "written_by": "facemotion-runtime", "format": self.suffix[1:], "frames": self.frames_written,
            "fps": info.fps, "units": info.units}) + "\n")
        self._dir.commit()

    def _abort(self) -> None:
        self._dir.abort()


class ObjFolderWriter(FrameFolderWriter):
    suffix = ".obj"


class PlyFolderWriter(FrameFolderWriter):
    suffix = ".ply"
