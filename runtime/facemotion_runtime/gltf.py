"""Binary glTF 2.0 (``.glb``) output of 4D face sequences: numpy and the standard library only.

Layout of a written file
------------------------
* One scene, one node, one mesh, one triangle primitive: ``POSITION`` (the *base*: frame 0, or a
  given neutral), ``indices`` (uint16, or uint32 past 65,535 vertices), optional ``NORMAL``.
* The animation is a set of **morph targets, one per keyframe** (every frame by default): target ``j``
  holds ``POSITION`` deltas ``frame_j - base`` (float32, with the ``min``/``max`` the spec requires) and,
  with ``normals="animated"``, ``NORMAL`` deltas. Target names are in ``mesh.extras.targetNames``.
* One ``weights`` animation, ``LINEAR``, keyed at the keyframe times ``t = frame / fps``: at key ``j``
  the weights are one-hot on target ``j``, so keyframe ``j`` plays exactly and the mesh moves linearly
  between neighbouring keyframes (a linear blend of two one-hot weight vectors is the linear blend of
  the two frames). With every frame a keyframe, frame ``i`` shows target ``i`` at weight 1.
* glTF is in metres: coordinates are converted from the sequence's units (facemotion: mm, x 0.001) and
  ``asset.extras`` says so. ``scenes[0].extras`` holds the fps, the frame count, the keyframe frame
  indices and the per-frame expression labels; ``mesh.extras`` the landmark vertex indices.

Size: ``K`` keyframes cost ``K x N x 12`` bytes of targets plus ``K x K x 4`` of weights (600 frames of a
5k-vertex face: ~36 MB); ``max_targets`` / ``keyframe_step`` keep fewer keyframes.

:func:`write_glb` writes a :class:`~facemotion_runtime.sequence.Sequence`; :class:`GlbWriter` streams
frames chunk by chunk (targets spooled to a temporary file, the JSON written at :meth:`GlbWriter.close`),
so memory stays bounded in sequence length; :func:`read_glb` reads a file written here back.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import normals
from ._atomic import atomic_path
from .errors import InputError, OutputError
from .units import UNITS

UNIT_TO_METRES = {u: mm / 1000.0 for u, mm in UNITS.items()}
NORMAL_MODES = (None, "base", "animated")
_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK = 0x46546C67, 0x4E4F534A, 0x004E4942
_FLOAT, _U16, _U32 = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_WEIGHT_ROWS = 256  # rows of the one-hot weight matrix written at a time


def _pad4(n: int) -> int:
    return (-n) % 4


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """glTF's unit normals, float32: :func:`facemotion_runtime.normals.vertex_normals`, ``(0, 0, 1)`` where undefined."""
    return normals.vertex_normals(vertices, faces, undefined=(0.0, 0.0, 1.0)).astype(np.float32)


class GlbWriter:
    """Stream a 4D sequence into a ``.glb`` with bounded memory.

    ``faces`` (F, 3) triangles; ``base`` (N, 3) the rest mesh in ``units`` (default: the first frame
    added); frames come through :meth:`add` as ``(t, N, 3)`` chunks in ``units``. A frame becomes a
    keyframe (a morph target) when its index is a multiple of ``keyframe_step``, when ``add`` marks it
    in ``keep``, or when it is the last frame. :meth:`close` writes the file atomically and returns its
    path; use as a context manager to discard everything on an exception.
    """

    def __init__(self, path: str | os.PathLike, faces: np.ndarray, *, base: np.ndarray | None = None,
                 fps: float = 30.0, units: str = "mm", normals: str | None = "base", keyframe_step: int = 1,
                 landmark_indices: np.ndarray | None = None, name: str = "face") -> None:
        if units not in UNIT_TO_METRES:
            raise InputError(f"unknown units '{units}'; use one of {sorted(UNIT_TO_METRES)}")
        if normals not in NORMAL_MODES:
            raise InputError(f"normals must be one of {NORMAL_MODES}, got {normals!r}")
        if not fps > 0 or keyframe_step < 1:
            raise InputError(f"fps must be > 0 and keyframe_step >= 1 (got {fps}, {keyframe_step})")
        self.path, self.fps, self.units, self.normals = Path(path), float(fps), units, normals
        self.scale, self.keyframe_step, self.name = UNIT_TO_METRES[units], int(keyframe_step), name
        self.faces = np.asarray(faces, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"faces must be (F, 3) triangles, got {self.faces.shape}")
        self.landmark_indices = None if landmark_indices is None else np.asarray(landmark_indices).tolist()
        self.base: np.ndarray | None = None
        if base is not None:
            self.base = self._metres(np.asarray(base)[None])[0]
        self.base_normals: np.ndarray | None = None
        self.labels: list[str] = []
        self.key_frames: list[int] = []
        self.target_views: list[tuple[int, int, list[float], list[float], int | None]] = []
        self._pending: tuple[int, np.ndarray] | None = None  # last frame, if not yet a keyframe
        self._spool = tempfile.TemporaryFile(prefix="facemotion-glb-", suffix=".bin")
        self._spooled = 0
        self._closed = False

    # -- frames -------------------------------------------------------------------------------------
    def _metres(self, vertices: np.ndarray) -> np.ndarray:
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 3 or v.shape[-1] != 3 or (self.base is not None and v.shape[1] != len(self.base)):
            expected = "(t, N, 3)" if self.base is None else f"(t, {len(self.base)}, 3)"
            raise InputError(f"frames must have shape {expected}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError("frames hold NaN or inf coordinates")
        if self.faces.max() >= v.shape[1]:
            raise InputError(f"faces point past the {v.shape[1]} vertices of the frames")
        return (v * self.scale).astype(np.float32)

    def add(self, vertices: np.ndarray, labels: list[str] | None = None,
            keep: np.ndarray | None = None) -> None:
        """Append frames ``(t, N, 3)`` (or one ``(N, 3)`` frame) with optional per-frame labels.

        ``keep`` (t,) bool forces which of these frames are keyframes (else ``keyframe_step`` decides).
        """
        if self._closed:
            raise OutputError("this GlbWriter is closed; create a new one")
        v = np.asarray(vertices)
        v = self._metres(v[None] if v.ndim == 2 else v)
        t = len(v)
        labels = [""] * t if labels is None else [str(s) for s in labels]
        if len(labels) != t:
            raise InputError(f"{t} frames but {len(labels)} labels")
        if self.base is None:
            self.base = v[0].copy()
        first = len(self.labels)
        idx = np.arange(first, first + t)
        mask = (idx % self.keyframe_step == 0) if keep is None else np.asarray(keep, dtype=bool).reshape(t)
        if mask.any():
            self._pending = None
            self._write_targets(idx[mask], v[mask])
        if not mask[-1]:
            self._pending = (int(idx[-1]), v[-1].copy())
        self.labels.extend(labels)

    def _write_targets(self, frames: np.ndarray, v: np.ndarray) -> None:
        delta = (v - self.base).astype(np.float32)
        nrm_delta = None
        if self.normals == "animated":
            nrm_delta = (vertex_normals(v, self.faces) - self._normals()).astype(np.float32)
        for j, frame in enumerate(frames):
            pos_off = self._spool_write(delta[j])
            nrm_off = None if nrm_delta is None else self._spool_write(nrm_delta[j])
            self.target_views.append((pos_off, delta[j].nbytes, delta[j].min(0).tolist(),
                                      delta[j].max(0).tolist(), nrm_off))
            self.key_frames.append(int(frame))

    def _spool_write(self, a: np.ndarray) -> int:
        off = self._spooled
        data = np.ascontiguousarray(a, dtype="<f4").tobytes()
        self._spool.write(data)
        self._spooled += len(data)
        return off

    def _normals(self) -> np.ndarray:
        if self.base_normals is None:
            self.base_normals = vertex_normals(self.base, self.faces)
        return self.base_normals

    # -- closing ------------------------------------------------------------------------------------
    def abort(self) -> None:
        """Drop everything; no file is written."""
        self._closed = True
        self._spool.close()

    def __enter__(self) -> GlbWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._closed:
            self.close()

    def close(self) -> Path:
        """Write the ``.glb`` (atomically) and return its path."""
        if self._closed:
            raise OutputError("this GlbWriter is already closed")
        if not self.labels:
            self.abort()
            raise InputError("no frames were added; a glTF animation needs at least one frame")
        if self._pending is not None:
            self._write_targets(np.array([self._pending[0]]), self._pending[1][None])
        try:
            return self._write_file()
        finally:
            self.abort()

    def _write_file(self) -> Path:
        views: list[dict] = []
        accessors: list[dict] = []
        tail = bytearray()
        bin_start = self._spooled  # tail bytes follow the spooled targets

        def view(offset: int, length: int, target: int | None = None) -> int:
            views.append({"buffer": 0, "byteOffset": offset, "byteLength": length}
                         | ({} if target is None else {"target": target}))
            return len(views) - 1

        def accessor(view_index: int, ctype: int, count: int, atype: str, **extra) -> int:
            accessors.append({"bufferView": view_index, "componentType": ctype, "count": count,
                              "type": atype} | extra)
            return len(accessors) - 1

        def put(a: np.ndarray, target: int | None = None) -> int:
            tail.extend(b"\0" * _pad4(len(tail)))
            off = bin_start + len(tail)
            data = np.ascontiguousarray(a).tobytes()
            tail.extend(data)
            return view(off, len(data), target)

        n = len(self.base)
        attrs = {"POSITION": accessor(put(self.base.astype("<f4"), _ARRAY_BUFFER), _FLOAT, n, "VEC3",
                                      min=self.base.min(0).tolist(), max=self.base.max(0).tolist())}
        if self.normals is not None:
            attrs["NORMAL"] = accessor(put(self._normals().astype("<f4"), _ARRAY_BUFFER), _FLOAT, n, "VEC3")
        itype, idt = (_U16, "<u2") if n <= 65535 else (_U32, "<u4")
        indices = accessor(put(self.faces.astype(idt).ravel(), _ELEMENT_ARRAY_BUFFER), itype,
                           self.faces.size, "SCALAR")
        targets = []
        for pos_off, length, lo, hi, nrm_off in self.target_views:
            tgt = {"POSITION": accessor(view(pos_off, length, _ARRAY_BUFFER), _FLOAT, n, "VEC3",
                                        min=lo, max=hi)}
            if nrm_off is not None:
                tgt["NORMAL"] = accessor(view(nrm_off, length, _ARRAY_BUFFER), _FLOAT, n, "VEC3")
            targets.append(tgt)
        k = len(targets)
        times = (np.asarray(self.key_frames, dtype=np.float64) / self.fps).astype("<f4")
        t_acc = accessor(put(times), _FLOAT, k, "SCALAR", min=[float(times[0])], max=[float(times[-1])])
        tail.extend(b"\0" * _pad4(len(tail)))
        w_off = bin_start + len(tail)
        w_acc = accessor(view(w_off, k * k * 4), _FLOAT, k * k, "SCALAR")
        gltf = {
            "asset": {"version": "2.0", "generator": "facemotion-runtime",
                      "extras": {"units": "metres", "source_units": self.units,
                                 "note": f"coordinates converted from {self.units} to metres "
                                         f"(x {self.scale:g}); multiply by {1 / self.scale:g} for {self.units}"}},
            "scene": 0,
            "scenes": [{"nodes": [0], "extras": {"fps": self.fps, "num_frames": len(self.labels),
                                                 "keyframes": self.key_frames, "labels": self.labels}}],
            "nodes": [{"mesh": 0, "name": self.name}],
            "meshes": [{"name": self.name, "weights": [0.0] * k,
                        "primitives": [{"attributes": attrs, "indices": indices, "mode": 4, "targets": targets}],
                        "extras": {"targetNames": [f"frame_{f:05d}" for f in self.key_frames]}
                        | ({} if self.landmark_indices is None else {"landmark_indices": self.landmark_indices})}],
            "animations": [{"name": "expression", "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
                            "samplers": [{"input": t_acc, "output": w_acc, "interpolation": "LINEAR"}]}],
            "accessors": accessors, "bufferViews": views,
            "buffers": [{"byteLength": w_off + k * k * 4}],
        }
        js = json.dumps(gltf, separators=(",", ":")).encode()
        js += b" " * _pad4(len(js))
        bin_len = w_off + k * k * 4
        bin_chunk = bin_len + _pad4(bin_len)
        total = 12 + 8 + len(js) + 8 + bin_chunk
        with atomic_path(self.path) as tmp, open(tmp, "wb") as fh:
            fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
            fh.write(struct.pack("<II", len(js), _JSON_CHUNK) + js)
            fh.write(struct.pack("<II", bin_chunk, _BIN_CHUNK))
            self._spool.seek(0)
            shutil.copyfileobj(self._spool, fh, 1 << 20)
            fh.write(tail)
            for r0 in range(0, k, _WEIGHT_ROWS):  # the one-hot (k, k) weights, a block of rows at a time
                rows = np.zeros((min(_WEIGHT_ROWS, k - r0), k), dtype="<f4")
                rows[np.arange(len(rows)), r0 + np.arange(len(rows))] = 1.0
                fh.write(rows.tobytes())
            fh.write(b"\0" * _pad4(bin_len))
        return self.path


def write_glb(sequence, path: str | os.PathLike, *, max_targets: int | None = None,
              base: np.ndarray | None = None, normals: str | None = "base") -> Path:
    """Write ``sequence`` (a :class:`~facemotion_runtime.sequence.Sequence`) as a binary glTF.

    Every frame is a morph target unless ``max_targets`` (>= 2) caps the keyframes: then that many
    evenly spaced frames (first and last included) are kept and the animation interpolates linearly
    between them. ``base`` (N, 3) in the sequence's units is the rest mesh (default: frame 0).
    ``normals``: ``"base"`` (rest-mesh normals), ``"animated"`` (also per-target normal deltas) or None.
    """
    T = sequence.num_frames
    keep = None
    if max_targets is not None:
        if max_targets < 2:
            raise InputError(f"max_targets must be at least 2 (first and last frame), got {max_targets}")
        if max_targets < T:
            keep = np.zeros(T, dtype=bool)
            keep[np.round(np.linspace(0, T - 1, max_targets)).astype(np.int64)] = True
    writer = GlbWriter(path, sequence.faces, base=base, fps=sequence.fps, units=sequence.units,
                       normals=normals, landmark_indices=sequence.landmark_indices)
    with writer:
        writer.add(sequence.vertices, sequence.labels, keep)
    return Path(path)


@dataclass
class GlbContents:
    """A ``.glb`` written by this module, read back: metres, as stored."""

    gltf: dict
    base: np.ndarray  # (N, 3)
    faces: np.ndarray  # (F, 3)
    targets: np.ndarray  # (K, N, 3) POSITION deltas
    times: np.ndarray  # (K,) seconds
    weights: np.ndarray  # (K, K) weights at each key time

    def frames(self) -> np.ndarray:
        """Vertices at each key time ``(K, N, 3)``: ``base + sum_j w_j target_j`` (metres)."""
        return self.base + np.einsum("kj,jnc->knc", self.weights, self.targets)


def read_glb(path: str | os.PathLike) -> GlbContents:
    """Parse a ``.glb`` written by :func:`write_glb` / :class:`GlbWriter` (single mesh and animation)."""
    data = Path(path).read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2 or total != len(data):
        raise InputError(f"{path} is not a glTF 2.0 binary file")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    gltf = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    if jtype != _JSON_CHUNK or btype != _BIN_CHUNK:
        raise InputError(f"{path} has unexpected GLB chunks")
    buf = memoryview(data)[28 + jlen:28 + jlen + blen]
    dtypes = {_FLOAT: "<f4", _U16: "<u2", _U32: "<u4"}
    widths = {"SCALAR": 1, "VEC3": 3}

    def get(i: int) -> np.ndarray:
        acc = gltf["accessors"][i]
        bv = gltf["bufferViews"][acc["bufferView"]]
        a = np.frombuffer(buf, dtype=dtypes[acc["componentType"]], count=acc["count"] * widths[acc["type"]],
                          offset=bv.get("byteOffset", 0) + acc.get("byteOffset", 0))
        return a.reshape(acc["count"], -1) if acc["type"] != "SCALAR" else a

    prim = gltf["meshes"][0]["primitives"][0]
    sampler = gltf["animations"][0]["samplers"][0]
    targets = np.stack([get(t["POSITION"]) for t in prim["targets"]])
    times = get(sampler["input"])
    return GlbContents(gltf, get(prim["attributes"]["POSITION"]), get(prim["indices"]).reshape(-1, 3),
                       targets, times, get(sampler["output"]).reshape(len(times), len(targets)))
