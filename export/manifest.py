"""``manifest.json`` of a models folder: sha256, size, kind and (for ONNX) the metadata of every file.

``python -m export.manifest models/`` rewrites it from the files present. The format is documented in
:mod:`facemotion_runtime.models`, which verifies it on load.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import onnx
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.decoders import LINEAR_FILE, RIG_FILE
from facemotion_runtime.landmark_fit import LANDMARK_FIT_FILE
from facemotion_runtime.models import FORMAT_VERSION, MANIFEST, sha256_file

from .metadata import read

FILE_KINDS = {RIG_FILE: "rig", LINEAR_FILE: "linear", LANDMARK_FIT_FILE: "landmark_fit"}


def describe(path: Path) -> dict:
    """The manifest entry of one file."""
    entry: dict = {"sha256": sha256_file(path), "bytes": path.stat().st_size}
    if path.suffix == ".onnx":
        meta = read(onnx.load(str(path), load_external_data=False))
        entry["kind"] = json.loads(meta.get("kind", '"unknown"'))
        entry["metadata"] = meta
    elif path.name in FILE_KINDS:
        entry["kind"] = FILE_KINDS[path.name]
    elif path.name.upper().startswith("LICENSE"):
        entry["kind"] = "licence"
    else:
        entry["kind"] = "face" if path.suffix in (".ply", ".obj") else "data"
    return entry


def write_manifest(directory: str | os.PathLike, names: list[str] | None = None, extra: dict | None = None) -> Path:
    """Write ``directory/manifest.json`` for ``names`` (default: every .onnx, .ply, .obj and .npz file);
    ``extra``: further top-level sections (``decoders``, ``source``), kept from the old manifest if None."""
    directory = Path(directory)
    if names is None:
        names = sorted(p.name for p in directory.iterdir() if p.suffix in (".onnx", ".ply", ".obj", ".npz")
                       or p.name.upper().startswith("LICENSE"))
    if extra is None and (directory / MANIFEST).is_file():
        try:
            old = json.loads((directory / MANIFEST).read_text())
            extra = {k: v for k, v in old.items() if k not in ("format_version", "files")}
        except (OSError, json.JSONDecodeError):
            extra = None
    manifest = {"format_version": FORMAT_VERSION, "files": {n: describe(directory / n) for n in names},
                **(extra or {})}
    with atomic_path(directory / MANIFEST) as tmp:
        tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    return directory / MANIFEST


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("directory", type=Path)
    args = ap.parse_args(argv)
    print(write_manifest(args.directory))


if __name__ == "__main__":
    main()
