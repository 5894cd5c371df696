"""Linear blendshape rigs read from a folder of OBJ files (ARKit-style, e.g. ICT-FaceKit).

Folder layout::

    neutral.obj                  the generic neutral (faces are read from here, once; quads are triangulated)
    expressions/<ARKit>.obj      full meshes, one per shape; delta = expression - neutral
    identities/*.obj             optional identity modes; delta = identity - neutral (sorted by file name)
    landmarks.json               {"multi_pie_68": [68 vertex indices], "units": "cm"}  (or a .txt of 68 ints)

Every OBJ must hold the neutral's vertices in the same order (the faces are assumed shared and are not
re-read). Coordinates are converted to **millimetres** (units "mm", "cm" or "m", from ``units=`` or the
landmark file). Parsed rigs are cached as ``.npz`` under ``<cache>/rigs`` (:func:`training.cache.cache_root`) keyed by the folder's file
names, sizes and modification times, so the ICT folder (153 OBJs, 11,248 vertices) loads in well under a
second after the first time.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.errors import FaceMotionError
from facemotion_runtime.mesh_io import read_mesh
from facemotion_runtime.units import UNITS

from training.cache import cache_root

from .rig import Rig

CACHE_VERSION = 1


class RigError(FaceMotionError):
    """A rig folder is incomplete or inconsistent (missing neutral, vertex counts, landmarks, units)."""


def repo_root() -> Path:
    """The repository root (the folder holding ``training/``)."""
    return Path(__file__).resolve().parents[2]


def ict_folder() -> Path:
    """Where ICT-FaceKit is expected: ``$FACEMOTION_ICT`` or ``<repo>/../shared/data/ict-face``."""
    env = os.environ.get("FACEMOTION_ICT")
    return Path(env) if env else repo_root().parent / "shared" / "data" / "ict-face"


def read_obj_vertices(path: Path) -> np.ndarray:
    """The ``v`` lines of an OBJ as (N, 3) float64, parsed in one vectorised call (extra columns dropped)."""
    lines = [ln[2:] for ln in path.read_bytes().split(b"\n") if ln.startswith(b"v ")]
    if not lines:
        raise RigError(f"{path} holds no vertices ('v' lines); re-export it as a full OBJ mesh")
    flat = np.fromstring(b" ".join(lines), dtype=np.float64, sep=" ")  # noqa: NPY201 (text mode is not deprecated)
    if flat.size == 3 * len(lines):
        return flat.reshape(-1, 3)
    return np.array([ln.split()[:3] for ln in lines], dtype=np.float64)  # vertex colours etc.


def _landmarks(folder: Path, num_vertices: int) -> tuple[np.ndarray, str | None]:
    """68 landmark indices and the units stated next to them (if any)."""
    units = None
    js = folder / "landmarks.json"
    if js.is_file():
        meta = json.loads(js.read_text())
        units = meta.get("units")
        if "multi_pie_68" not in meta:
            raise RigError(f"{js} has no key 'multi_pie_68'; add the 68 Multi-PIE landmark vertex indices")
        idx = np.asarray(meta["multi_pie_68"], dtype=np.int64)
        src = js
    else:
        txts = sorted(folder.glob("*.txt"))
        txts = [t for t in txts if t.name == "landmarks.txt"] or txts
        if not txts:
            raise RigError(f"{folder} has no landmarks: add landmarks.json with key 'multi_pie_68' "
                           "or a landmarks.txt with 68 vertex indices")
        src = txts[0]
        idx = np.asarray(src.read_text().split(), dtype=np.int64)
    if idx.shape != (68,):
        raise RigError(f"{src} gives {idx.size} landmark indices; it must list exactly 68 (Multi-PIE)")
    if idx.min() < 0 or idx.max() >= num_vertices:
        raise RigError(f"{src} has landmark indices outside the neutral's {num_vertices} vertices")
    return idx, units


def _folder_key(folder: Path, files: list[Path], units: str | None, name: str) -> str:
    h = hashlib.sha256(f"v{CACHE_VERSION}|{folder.resolve()}|{units}|{name}".encode())
    for f in files:
        st = f.stat()
        h.update(f"{f.relative_to(folder)}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:20]


def _parse_folder(folder: Path, units: str | None, name: str) -> Rig:
    neutral_path = folder / "neutral.obj"
    if not neutral_path.is_file():
        raise RigError(f"{folder} has no neutral.obj; a rig folder needs the generic neutral mesh there")
    mesh = read_mesh(neutral_path)
    n = len(mesh.vertices)
    landmarks, file_units = _landmarks(folder, n)
    units = units or file_units
    if units not in UNITS:
        raise RigError(f"units of rig folder {folder} are {units!r}; pass units='mm'|'cm'|'m' "
                       "or put \"units\" in landmarks.json")
    scale = UNITS[units]

    def deltas(sub: str) -> tuple[list[str], np.ndarray]:
        paths = sorted((folder / sub).glob("*.obj"))
        out = np.empty((len(paths), n, 3))
        for i, p in enumerate(paths):
            v = read_obj_vertices(p)
            if len(v) != n:
                raise RigError(f"{p} has {len(v)} vertices but neutral.obj has {n}; every shape must be a "
                               "full mesh with the neutral's vertices in the same order")
            out[i] = (v - mesh.vertices) * scale
        return [p.stem for p in paths], out

    names, shape_deltas = deltas("expressions")
    if not names:
        raise RigError(f"{folder}/expressions holds no .obj shapes; add one OBJ per ARKit expression")
    _, identity = deltas("identities")
    return Rig(name=name, neutral=mesh.vertices * scale, faces=mesh.faces, landmarks=landmarks,
               shape_names=names, shape_deltas=shape_deltas, identity_basis=identity, units="mm")


def load_rig_folder(path: str | os.PathLike, units: str | None = None, name: str | None = None,
                    use_cache: bool = True) -> Rig:
    """Load (and cache) an ARKit-style rig folder as a :class:`Rig` in millimetres."""
    folder = Path(path)
    if not folder.is_dir():
        raise RigError(f"rig folder {folder} does not exist; give a folder with neutral.obj and expressions/")
    name = name or folder.name
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in (".obj", ".json", ".txt"))
    cache = cache_root("rigs", create=True) / f"{name}-{_folder_key(folder, files, units, name)}.npz"
    if use_cache and cache.is_file():
        try:
            with np.load(cache, allow_pickle=False) as z:
                return Rig(name=str(z["name"]), neutral=z["neutral"], faces=z["faces"], landmarks=z["landmarks"],
                           shape_names=[str(s) for s in z["shape_names"]],
                           shape_deltas=z["shape_deltas"].astype(np.float64),
                           identity_basis=z["identity_basis"].astype(np.float64), units="mm")
        except (OSError, KeyError, ValueError):
            pass  # a broken cache file is rebuilt below
    rig = _parse_folder(folder, units, name)
    if use_cache:
        with atomic_path(cache) as tmp:
            np.savez(tmp, name=np.asarray(rig.name), neutral=rig.neutral, faces=rig.faces, landmarks=rig.landmarks,
                     shape_names=np.asarray(rig.shape_names), shape_deltas=rig.shape_deltas.astype(np.float32),
                     identity_basis=rig.identity_basis.astype(np.float32))
        # the first load and cached loads must agree: round the deltas as the cache stores them
        rig.shape_deltas = rig.shape_deltas.astype(np.float32).astype(np.float64)
        rig.identity_basis = rig.identity_basis.astype(np.float32).astype(np.float64)
    return rig


def load_ict_rig(use_cache: bool = True) -> Rig:
    """The ICT-FaceKit face rig (53 ARKit expressions, 100 identity modes, 11,248 vertices, mm)."""
    folder = ict_folder()
    if not (folder / "neutral.obj").is_file():
        raise RigError(f"ICT-FaceKit not found at {folder}; put the ict-face folder there "
                       "(../shared/data/ict-face from the repo root) or set $FACEMOTION_ICT to it")
    return load_rig_folder(folder, name="ict", use_cache=use_cache)
