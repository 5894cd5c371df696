"""``manifest.json`` of a models folder: its schema, the file names it may use, and verified reads.

A models folder is user input (``--models DIR``), so nothing in its manifest is trusted:

* the manifest itself must be a regular file of at most :data:`MAX_MANIFEST_BYTES`, a JSON object with
  ``format_version`` and a ``files`` object; each entry an object with ``sha256`` (64 hex digits),
  ``bytes`` (an integer >= 0, at most :data:`MAX_FILE_BYTES`), optional ``kind`` (a string) and
  ``metadata`` (an object of string -> string);
* a file name must be a plain name (no folder part, not ``.``/``..``, no NUL): only files directly inside
  the folder are read, and a symbolic link among them must stay inside the folder;
* a file is read once, into memory, and its size and sha256 are checked before anything parses it
  (:func:`read_verified`); the caller parses those same bytes, so a file swapped after the check is
  never used.

Every problem raises :class:`~facemotion_runtime.errors.ModelError` naming the file and the fix.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from pathlib import Path

from .contracts import FORMAT_VERSION
from .errors import ModelError

MANIFEST = "manifest.json"
MAX_MANIFEST_BYTES = 16 << 20  # ours is ~60 kB (the prototypes); a bigger one is not a manifest
MAX_FILE_BYTES = 2 << 30  # a model file read into memory (ours: 3.6 MB)
FIX = "reinstall facemotion-runtime or rebuild the models (python -m export.build_default_models)"
_SHA256 = re.compile(r"[0-9a-f]{64}")


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_name(name: object, where: str) -> str:
    """``name`` if it is a plain file name inside the folder, else :class:`ModelError`."""
    if (not isinstance(name, str) or name in ("", ".", "..") or "/" in name or "\\" in name or "\0" in name
            or os.path.isabs(name) or Path(name).name != name):
        raise ModelError(f"{where} names the file {name!r}; a models folder may only list plain file names "
                         "inside it (no folders, no '..', no absolute paths); rebuild the models")
    return name


def _regular_inside(directory: Path, name: str) -> os.stat_result | None:
    """``stat`` of ``directory/name`` if it is a regular file that resolves inside ``directory``; None if absent."""
    path = directory / name
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise ModelError(f"model file {name} in {directory} cannot be read ({exc.strerror}); {FIX}") from None
    if not stat.S_ISREG(st.st_mode):
        raise ModelError(f"model file {name} in {directory} is not a regular file; {FIX}")
    if path.is_symlink() and directory.resolve() not in path.resolve().parents:
        raise ModelError(f"model file {name} in {directory} is a link to a file outside the folder; "
                         "copy the file into the models folder")
    return st


def _entry(name: str, entry: object, where: str) -> dict:
    if not isinstance(entry, dict):
        raise ModelError(f"{where}: the entry of {name} is not an object; rebuild the models")
    sha, size = entry.get("sha256"), entry.get("bytes")
    if not isinstance(sha, str) or not _SHA256.fullmatch(sha):
        raise ModelError(f"{where}: the sha256 of {name} is not 64 lowercase hex digits; rebuild the models")
    if not isinstance(size, int) or isinstance(size, bool) or not 0 <= size <= MAX_FILE_BYTES:
        raise ModelError(f"{where}: the size ('bytes') of {name} is not an integer in [0, {MAX_FILE_BYTES}]; "
                         "rebuild the models")
    if not isinstance(entry.get("kind", ""), str):
        raise ModelError(f"{where}: the 'kind' of {name} is not a string; rebuild the models")
    meta = entry.get("metadata", {})
    if not isinstance(meta, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in meta.items()):
        raise ModelError(f"{where}: the metadata of {name} is not an object of strings (JSON-encoded values); "
                         "rebuild the manifest (python -m export.manifest DIR)")
    return entry


def read_manifest(directory: Path, required: tuple[str, ...] = ()) -> dict:
    """Load ``manifest.json`` and check its schema and file names (nothing else is read)."""
    directory = Path(directory)
    where = str(directory / MANIFEST)
    st = _regular_inside(directory, MANIFEST)
    if st is None:
        raise ModelError(f"{directory} holds no {MANIFEST}; give a folder built by export.build_default_models")
    if st.st_size > MAX_MANIFEST_BYTES:
        raise ModelError(f"{where} is {st.st_size} bytes, more than a manifest can be "
                         f"({MAX_MANIFEST_BYTES}); rebuild the models")
    try:
        manifest = json.loads((directory / MANIFEST).read_bytes().decode("utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise ModelError(f"{where} is unreadable ({type(exc).__name__}: {exc}); rebuild or reinstall the models") from None
    version = manifest.get("format_version") if isinstance(manifest, dict) else "?"
    if not isinstance(manifest, dict) or version != FORMAT_VERSION or isinstance(version, bool):
        raise ModelError(f"{where} has format version {version!r}, expected {FORMAT_VERSION}; "
                         "upgrade facemotion-runtime or rebuild the models")
    files = manifest.get("files")
    if not isinstance(files, dict):
        raise ModelError(f"{where}: 'files' is not an object of file entries; rebuild the models")
    for name, entry in files.items():
        _entry(check_name(name, where), entry, where)
        if name == MANIFEST:
            raise ModelError(f"{where} lists itself; rebuild the models")
    for name in required:
        if name not in files:
            raise ModelError(f"{where} does not list {name}; rebuild the models")
    return manifest


def file_status(directory: Path, name: str, entry: dict) -> str:
    """'ok', 'missing', 'truncated' (size differs) or 'modified' (sha256 differs) of a checked entry."""
    st = _regular_inside(Path(directory), check_name(name, MANIFEST))
    if st is None:
        return "missing"
    if st.st_size != entry["bytes"]:
        return "truncated"
    return "ok" if sha256_file(Path(directory) / name) == entry["sha256"] else "modified"


def read_verified(directory: Path, name: str, entry: dict) -> bytes:
    """The bytes of ``directory/name``, read once, after checking their size and sha256 against ``entry``."""
    directory = Path(directory)
    st = _regular_inside(directory, check_name(name, MANIFEST))
    if st is None:
        raise ModelError(f"model file {name} is missing from {directory}; {FIX}")
    if st.st_size != entry["bytes"]:
        raise ModelError(f"model file {name} is truncated or resized ({st.st_size} bytes, manifest says "
                         f"{entry['bytes']}); {FIX}")
    try:
        with open(directory / name, "rb") as fh:
            data = fh.read(entry["bytes"] + 1)
    except OSError as exc:
        raise ModelError(f"model file {name} in {directory} cannot be read ({exc.strerror}); {FIX}") from None
    if len(data) != entry["bytes"]:
        raise ModelError(f"model file {name} changed size while it was read; {FIX}")
    if hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise ModelError(f"model file {name} does not match its sha256 in {MANIFEST} (tampered or corrupt); {FIX}")
    return data
