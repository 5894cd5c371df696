"""Property-based fuzzing (hypothesis) of the mesh readers, the transfer-track reader and the models-folder check.

Each case is a file (or models folder) derived from a valid one by random damage: byte flips,
truncation, inserted bytes, replaced tokens (nan, 1e309, -1, huge counts, non-UTF-8 bytes), duplicated
or deleted lines, random arrays of any dtype and shape, npz headers claiming huge shapes, manifests
with any JSON value anywhere (file names such as ``../sentinel.onnx`` or an absolute path included),
model metadata of any type, and model bytes damaged and re-hashed so that parsing is reached.

For every case the reader must either return a valid result or raise a
:class:`~facemotion_runtime.errors.FaceMotionError` subclass with a one-line message; any other exception
fails the test. A Python audit hook records every file opened while the reader runs: none may be opened
for writing, and none may be read outside the case's folder except the interpreter's and the project's
own modules (a sentinel file beside the case, with the right sha256, is never opened).

The runs are bounded (``max_examples``, derandomised, no example database) so the file takes well under
a minute; ``FACEMOTION_FUZZ_REPORT=PATH`` writes the counts as JSON (``benchmarks/fuzz_report.py`` does,
for ``docs/reliability.md``).
"""

from __future__ import annotations

import collections
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime  # noqa: F401  (imported here: its import reads /etc/os-release, which is not the readers')
import pytest
import trimesh  # noqa: F401  (likewise imported before the watch starts)
from _standins import cached_models
from facemotion_runtime.errors import FaceMotionError
from facemotion_runtime.mesh_io import read_mesh, write_mesh
from facemotion_runtime.models import ModelBundle
from facemotion_runtime.tracks import read_track
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = {"mesh": 300, "track": 200, "models": 80}
FUZZ = settings(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=list(HealthCheck))
COUNTS: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
SECONDS: dict[str, float] = collections.defaultdict(float)
K = 68
LANDMARKS = np.arange(K) * 2  # the track reader's landmark indices: a 136+ vertex topology


# ------------------------------------------------------------------------------ file-access watch
class Watch:
    """Records the files opened (and how) while active, through a Python audit hook."""

    def __init__(self):
        self.active = False
        self.events: list[tuple[str, str]] = []
        sys.addaudithook(self._hook)

    def _hook(self, event, args):
        if not self.active or event != "open" or not isinstance(args[0], (str, bytes, os.PathLike)):
            return
        mode, flags = args[1], args[2]
        write = (isinstance(mode, str) and any(c in mode for c in "wax+")) or (
            isinstance(flags, int) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_TRUNC))
        self.events.append((os.fsdecode(args[0]), "write" if write else "read"))


WATCH = Watch()
_LIBRARY_ROOTS = {str(Path(p).resolve()) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix, REPO)}


def _checked_call(kind: str, case_dir: Path, fn):
    """Run ``fn``; count the outcome; fail on another exception, a write, or a read outside ``case_dir``."""
    WATCH.events.clear()
    WATCH.active = True
    t0 = time.perf_counter()
    try:
        result = fn()
        outcome = "valid"
    except FaceMotionError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and "\r" not in msg, repr(msg)
        result, outcome = None, type(exc).__name__
    except Exception:
        COUNTS[kind]["crash"] += 1
        raise
    finally:
        WATCH.active = False
        SECONDS[kind] += time.perf_counter() - t0
    inside = str(case_dir.resolve())
    for path, how in WATCH.events:
        assert how == "read", f"{kind} reader opened {path} for writing"
        real = os.path.realpath(path)
        allowed = real.startswith(inside + os.sep) or any(real.startswith(r + os.sep) for r in _LIBRARY_ROOTS)
        assert allowed and "sentinel" not in real, f"{kind} reader opened {path} outside {case_dir}"
    COUNTS[kind]["tried"] += 1
    COUNTS[kind][outcome] += 1
    return result


@pytest.fixture(scope="module", autouse=True)
def _report():
    yield
    path = os.environ.get("FACEMOTION_FUZZ_REPORT")
    if path:
        out = {k: {"counts": dict(v), "seconds": round(SECONDS[k], 2), "max_examples": EXAMPLES[k]}
               for k, v in sorted(COUNTS.items())}
        Path(path).write_text(json.dumps(out, indent=1, sort_keys=True) + "\n")


# --------------------------------------------------------------------------------- byte mutations
TOKENS = [b"nan", b"-inf", b"1e309", b"-1", b"0", b"4294967296", b"1000000000000", b"1e300", b"", b"x",
          b"\xff\xfe", b"\xe9", b"3.5", b"property float x", b"element vertex 99999999999", b"f 1 2 99",
          b"v 1 2", b"\x00", b"end_header", b"ply"]

mutation = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 1 << 20), st.integers(0, 255)),
    st.tuples(st.just("cut"), st.integers(0, 1 << 20), st.just(0)),
    st.tuples(st.just("insert"), st.integers(0, 1 << 20), st.binary(min_size=1, max_size=12)),
    st.tuples(st.just("token"), st.integers(0, 1 << 20), st.sampled_from(TOKENS)),
    st.tuples(st.just("dupline"), st.integers(0, 1 << 20), st.just(0)),
    st.tuples(st.just("dropline"), st.integers(0, 1 << 20), st.just(0)),
)


def mutate(data: bytes, ops) -> bytes:
    for op, pos, arg in ops:
        if not data:
            data = b"" if op != "insert" else arg
            continue
        i = pos % len(data)
        if op == "flip":
            data = data[:i] + bytes([arg]) + data[i + 1:]
        elif op == "cut":
            data = data[:i]
        elif op == "insert":
            data = data[:i] + arg + data[i:]
        else:
            lines = data.split(b"\n")
            j = pos % len(lines)
            if op == "token":
                words = lines[j].split(b" ")
                words[pos % len(words)] = arg
                lines[j] = b" ".join(words)
            elif op == "dupline":
                lines.insert(j, lines[j])
            else:
                del lines[j]
            data = b"\n".join(lines)
    return data


# ------------------------------------------------------------------------------------------ meshes
def _seed_meshes() -> dict[str, bytes]:
    rng = np.random.default_rng(1)
    v = rng.normal(size=(8, 3))
    f = np.array([[0, 1, 2], [2, 3, 0], [4, 5, 6], [6, 7, 4], [1, 5, 6]])
    with tempfile.TemporaryDirectory() as d:
        out = {".ply": write_mesh(Path(d) / "m.ply", v, f).read_bytes(),
               ".obj": write_mesh(Path(d) / "m.obj", v, f).read_bytes()}
    head = b"ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\n"
    out["ascii.ply"] = head + (b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                               b"0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    out["quads.obj"] = b"# quads\nmtllib sentinel.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nf 1//1 2//1 3//1 4//1\n"
    return out


SEED_MESHES = _seed_meshes()


@settings(FUZZ, max_examples=EXAMPLES["mesh"])
@given(st.sampled_from(sorted(SEED_MESHES)), st.lists(mutation, max_size=4), st.sampled_from([False] * 5 + [True]))
def test_fuzz_mesh_reader(seed, ops, swap_suffix):
    data = mutate(SEED_MESHES[seed], ops)
    suffix = Path(seed).suffix or seed
    if swap_suffix:
        suffix = ".obj" if suffix == ".ply" else ".ply"
    with tempfile.TemporaryDirectory() as d:
        case = Path(d) / "case"
        case.mkdir()
        (Path(d) / "sentinel.mtl").write_text("newmtl x\n")
        path = case / f"mesh{suffix}"
        path.write_bytes(data)
        mesh = _checked_call("mesh", case, lambda: read_mesh(path))
    if mesh is not None:
        assert mesh.vertices.dtype == np.float64 and mesh.vertices.ndim == 2 and mesh.vertices.shape[1] == 3
        assert np.all(np.isfinite(mesh.vertices)) and len(mesh.vertices) > 0
        assert mesh.faces.shape[1] == 3 and 0 <= mesh.faces.min() and mesh.faces.max() < len(mesh.vertices)


# ------------------------------------------------------------------------------------------ tracks
DTYPES = ["<f8", "<f4", "<i8", "|i1", "|b1", "<U3", "<c16", ">f8"]
shape_dim = st.sampled_from([0, 1, 2, 3, 5, K, 136, 140])
array = st.tuples(st.sampled_from(DTYPES), st.lists(shape_dim, min_size=0, max_size=3),
                  st.sampled_from([0.0, 1.0, -1.0, 1e300, np.nan, 50.0]))


def _make_array(dtype, shape, value, rng):
    a = rng.normal(50.0, 10.0, size=shape) + value
    if np.dtype(dtype).kind in "US":
        return np.full(shape, "abc", dtype=dtype)
    with np.errstate(all="ignore"):
        return a.astype(dtype)


@settings(FUZZ, max_examples=EXAMPLES["track"])
@given(st.dictionaries(st.sampled_from(["landmarks", "track", "neutral", "vertices", "landmark_indices",
                                        "other"]), array, max_size=3),
       st.booleans(), st.lists(mutation, max_size=3),
       st.one_of(st.none(), st.tuples(st.sampled_from(["landmarks", "vertices"]),
                                      st.lists(st.integers(0, 10**13), min_size=1, max_size=3))))
def test_fuzz_track_reader(arrays, good_landmarks, ops, claimed):
    rng = np.random.default_rng(0)
    content = {k: _make_array(*spec, rng) for k, spec in arrays.items()}
    if good_landmarks:
        content["landmarks"] = rng.normal(50.0, 10.0, size=(4, K, 3))
    with tempfile.TemporaryDirectory() as d:
        case = Path(d) / "case"
        case.mkdir()
        path = case / "track.npz"
        np.savez(path, **content)
        if claimed is not None:  # a member whose header claims a shape its bytes do not hold
            import io
            import zipfile

            buf = io.BytesIO()
            np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False,
                                                       "shape": tuple(claimed[1])})
            with zipfile.ZipFile(path, "a") as zf:
                zf.writestr(f"{claimed[0]}.npy", buf.getvalue() + b"\0" * 64)
        path.write_bytes(mutate(path.read_bytes(), ops))
        result = _checked_call("track", case, lambda: read_track(path, LANDMARKS))
    if result is not None:
        track, neutral = result
        assert track.dtype == np.float64 and track.ndim == 3 and track.shape[1:] == (K, 3) and len(track) > 0
        assert neutral is None or neutral.shape == (K, 3)


# ------------------------------------------------------------------------------------ models folder
json_value = st.recursive(
    st.none() | st.booleans() | st.integers(-2, 10**12) | st.floats(allow_nan=False) |
    st.sampled_from(["", ".", "..", "../sentinel.onnx", "SENTINEL", "a/b", "manifest.json", "decoder.onnx",
                     '"mm"', "[1, 2]", "{}", "\u00e9"]),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=6)


def _paths(obj, prefix=()):
    yield prefix
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k != "prototypes":  # 13x68x3 numbers: too many paths to be useful
                yield from _paths(v, prefix + (k,))
    elif isinstance(obj, list) and len(obj) < 20:
        for i, v in enumerate(obj):
            yield from _paths(v, prefix + (i,))


def _set(obj, path, value):
    for key in path[:-1]:
        obj = obj[key]
    obj[path[-1]] = value


@pytest.fixture(scope="module")
def models_source(tmp_path_factory):
    return cached_models(tmp_path_factory)


models_damage = st.one_of(
    st.tuples(st.just("manifest-value"), st.integers(0, 10**6), json_value),
    st.tuples(st.just("metadata"), st.integers(0, 10**6), json_value),
    st.tuples(st.just("rename"), st.integers(0, 10**6), json_value),
    st.tuples(st.just("file-bytes"), st.integers(0, 10**6), st.lists(mutation, min_size=1, max_size=3)),
    st.tuples(st.just("manifest-bytes"), st.integers(0, 10**6), st.lists(mutation, min_size=1, max_size=3)),
)


@settings(FUZZ, max_examples=EXAMPLES["models"])
@given(damage=st.lists(models_damage, min_size=1, max_size=2))
def test_fuzz_models_folder(models_source, damage):
    with tempfile.TemporaryDirectory() as d:
        case = shutil.copytree(models_source, Path(d) / "case")
        sentinel = Path(d) / "sentinel.onnx"
        shutil.copy(case / "decoder.onnx", sentinel)  # right sha256 for a manifest that names it
        manifest_path = case / "manifest.json"
        for kind, pick, value in damage:
            text = manifest_path.read_bytes()
            try:
                m = json.loads(text)
                files = m["files"]
            except (ValueError, TypeError, KeyError):
                m = files = None
            if kind == "manifest-bytes" or not isinstance(files, dict) or not files:
                manifest_path.write_bytes(mutate(text, value if kind.endswith("bytes") else []))
                continue
            names = sorted(files)
            name = names[pick % len(names)]
            if value == "SENTINEL":
                value = str(sentinel)
            if kind == "manifest-value":
                paths = list(_paths(m))[1:]
                _set(m, paths[pick % len(paths)], value)
            elif kind == "metadata" and isinstance(files[name], dict) and isinstance(files[name].get("metadata"), dict):
                meta = files[name]["metadata"]
                keys = sorted(meta) or ["x"]
                meta[keys[pick % len(keys)]] = value if isinstance(value, str) else json.dumps(value)
            elif kind == "rename" and isinstance(value, str):
                files[value] = files.pop(name)
            elif kind == "file-bytes" and (case / name).is_file() and isinstance(files[name], dict):
                data = mutate((case / name).read_bytes(), value)
                (case / name).write_bytes(data)
                files[name]["bytes"], files[name]["sha256"] = len(data), hashlib.sha256(data).hexdigest()
            manifest_path.write_text(json.dumps(m))
        bundle = _checked_call("models", case, lambda: ModelBundle(case, threads=1).open())
    if bundle is not None:
        assert len(bundle.labels) > 0 and bundle.face.vertices.shape[1] == 3


def test_reliability_doc_shows_the_recorded_fuzz_figures():
    """docs/reliability.md carries the table benchmarks/fuzz_report.py rendered from the last recorded run
    of this file, with this file's example bounds and zero crashes."""
    from benchmarks.fuzz_report import DOC, RESULT, table

    recorded = json.loads(RESULT.read_text())["targets"]
    assert {k: v["max_examples"] for k, v in recorded.items()} == EXAMPLES
    assert all(v["counts"].get("crash", 0) == 0 and v["counts"]["tried"] > 0 for v in recorded.values())
    assert table(recorded) in DOC.read_text()
