"""Binary glTF 2.0 (``.glb``) output of 4D face sequences: numpy and the standard library only.

Layout of a written file
------------------------
* One scene, one node, one mesh, one triangle primitive: ``POSITION`` (the *base*: frame 0, or a
  given neutral), ``indices`` (uint16, or uint32 past 65,535 vertices), optional ``NORMAL`` and
  ``TEXCOORD_0`` (the mesh's UVs, :func:`texcoords`).
* The animation is a set of **morph targets, one per keyframe** (every frame by default): target ``j``
  holds ``POSITION`` deltas ``frame_j - base`` (float32, with the ``min``/``max`` the spec requires) and,
  with ``normals="animated"``, ``NORMAL`` deltas. Target names are in ``mesh.extras.targetNames``.
* One ``weights`` animation, ``LINEAR``, keyed at the keyframe times ``t = frame / fps``: at key ``j``
  the weights are one-hot on target ``j``, so keyframe ``j`` plays exactly and the mesh moves linearly
  between neighbouring keyframes (a linear blend of two one-hot weight vectors is the linear blend of
  the two frames). With every frame a keyframe, frame ``i`` shows target ``i`` at weight 1. A last key
  at ``frames / fps`` holds the last frame for one frame period, so the animation lasts
  ``frames / fps`` seconds, as players expect (K targets, K + 1 keys).
* glTF is in metres: coordinates are converted from the sequence's units (facemotion: mm, x 0.001) and
  ``asset.extras`` says so. ``scenes[0].extras`` holds the fps, the frame count, the keyframe frame
  indices and the per-frame expression labels; ``mesh.extras`` the landmark vertex indices.

Size: ``K`` keyframes cost ``K x N x 12`` bytes of targets plus ``(K + 1) x K x 4`` of weights (600 frames
of a 5k-vertex face: ~36 MB); ``max_targets`` / ``keyframe_step`` keep fewer keyframes. A GLB's sizes are
32-bit, so a file must stay under 4 GiB: :func:`glb_size` estimates it, and a writer told the frame count
refuses a too large file before any work (and any writer as soon as the frames added pass the limit).

:func:`write_glb` writes a :class:`~facemotion_runtime.sequence.Sequence`; :class:`GlbWriter` streams
frames chunk by chunk (targets spooled to a temporary file, the JSON written at :meth:`GlbWriter.close`),
so memory stays bounded in sequence length; :func:`~facemotion_runtime.gltf_read.read_glb` reads a file written here back. The spool
is an unnamed temporary file beside the output (not in ``$TMPDIR``); any ``OSError`` while writing
becomes a one-line :class:`~facemotion_runtime.errors.OutputError`.
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import tempfile
from pathlib import Path

import numpy as np

from . import normals
from ._atomic import (
    ClosingWriter,
    abort_on_error,
    absolute,
    atomic_path,
    os_error,
    prepare_parent,
    remove_created,
)
from .errors import InputError, OutputError
from .limits import check_fps
from .units import UNITS

UNIT_TO_METRES = {u: mm / 1000.0 for u, mm in UNITS.items()}
NORMAL_MODES = (None, "base", "animated")
_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK = 0x46546C67, 0x4E4F534A, 0x004E4942
_FLOAT, _U16, _U32 = 5126, 5123, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_WEIGHT_ROWS = 256  # rows of the one-hot weight matrix written at a time
GLB_LIMIT = (1 << 32) - 1  # the GLB header's total length is a uint32
_JSON_PER_TARGET = 600  # bytes of JSON per morph target, an upper bound (accessors, views, name, key)


def glb_size(keyframes: int, num_vertices: int, num_faces: int, normals: str | None = "base",
             labels_bytes: int = 0) -> int:
    """An upper estimate of the bytes of a ``.glb`` with ``keyframes`` morph targets."""
    per_target = num_vertices * 12 * (2 if normals == "animated" else 1)
    base = num_vertices * 12 * (1 if normals is None else 2) + num_faces * 3 * (2 if num_vertices <= 65535 else 4)
    weights = (keyframes + 1) * (keyframes * 4 + 4)
    return 4096 + base + keyframes * (per_target + _JSON_PER_TARGET) + weights + labels_bytes


def _too_large(path, frames: int, num_vertices: int, size: int) -> OutputError:
    return OutputError(f"{path}: a .glb of {frames:,} frames x {num_vertices:,} vertices would take about "
                       f"{size / (1 << 30):.1f} GiB, over the 4 GiB limit of the GLB format (its sizes are "
                       "32-bit); write a .npz or a frame folder, or fewer frames")


def _pad4(n: int) -> int:
    return (-n) % 4


def texcoords(uv: np.ndarray) -> np.ndarray:
    """Per-vertex texture coordinates (N, 2) (OBJ convention, v up) as glTF's ``TEXCOORD_0`` (v down), float32."""
    t = np.asarray(uv, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 2 or not np.all(np.isfinite(t)):
        raise InputError(f"uv must be (N, 2) finite texture coordinates, got {t.shape}")
    return np.stack([t[:, 0], 1.0 - t[:, 1]], axis=1).astype("<f4")


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """glTF's unit normals, float32: :func:`facemotion_runtime.normals.vertex_normals`, ``(0, 0, 1)`` where undefined."""
    return normals.vertex_normals(vertices, faces, undefined=(0.0, 0.0, 1.0)).astype(np.float32)


class GlbWriter(ClosingWriter):
    """Stream a 4D sequence into a ``.glb`` with bounded memory.

    ``faces`` (F, 3) triangles; ``base`` (N, 3) the rest mesh in ``units`` (default: the first frame
    added); frames come through :meth:`add` as ``(t, N, 3)`` chunks in ``units``. ``frames`` (the total to
    come, if known) lets the writer refuse a file over the 4 GiB GLB limit before any work. A frame becomes a
    keyframe (a morph target) when its index is a multiple of ``keyframe_step``, when ``add`` marks it
    in ``keep``, or when it is the last frame. :meth:`close` writes the file atomically and returns its
    path; use as a context manager to discard everything on an exception.
    """

    def __init__(self, path: str | os.PathLike, faces: np.ndarray, *, base: np.ndarray | None = None,
                 fps: float = 30.0, units: str = "mm", normals: str | None = "base", keyframe_step: int = 1,
                 landmark_indices: np.ndarray | None = None, name: str = "face", frames: int | None = None,
                 num_vertices: int | None = None, uv: np.ndarray | None = None) -> None:
        if units not in UNIT_TO_METRES:
            raise InputError(f"unknown units '{units}'; use one of {sorted(UNIT_TO_METRES)}")
        if normals not in NORMAL_MODES:
            raise InputError(f"normals must be one of {NORMAL_MODES}, got {normals!r}")
        if keyframe_step < 1:
            raise InputError(f"keyframe_step must be >= 1, got {keyframe_step}")
        self.path, self.fps, self.units, self.normals = Path(path), check_fps(fps), units, normals
        self.scale, self.keyframe_step, self.name = UNIT_TO_METRES[units], int(keyframe_step), name
        self.faces = np.asarray(faces, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"faces must be (F, 3) triangles, got {self.faces.shape}")
        self.landmark_indices = None if landmark_indices is None else np.asarray(landmark_indices).tolist()
        self.uv = None if uv is None else texcoords(uv)
        self.base: np.ndarray | None = None
        if base is not None:
            self.base = self._metres(np.asarray(base)[None])[0]
        self.base_normals: np.ndarray | None = None
        self.labels: list[str] = []
        self.key_frames: list[int] = []
        self.target_views: list[tuple[int, int, list[float], list[float], int | None]] = []
        self._pending: tuple[int, np.ndarray] | None = None  # last frame, if not yet a keyframe
        n = num_vertices if num_vertices is not None else (None if self.base is None else len(self.base))
        if frames is not None and n is not None:
            keys = -(-int(frames) // self.keyframe_step) + 1
            size = glb_size(min(keys, int(frames)), n, len(self.faces), normals, 64 * int(frames))
            if size > GLB_LIMIT:
                raise _too_large(self.path, int(frames), n, size)
        self._spooled = 0
        self._closed = False
        self._created = prepare_parent(self.path)
        try:  # unnamed where the OS allows (O_TMPFILE), beside the output: never in a full $TMPDIR
            self._spool = tempfile.TemporaryFile(prefix=f".{absolute(self.path).name}.", suffix=".spool",
                                                 dir=absolute(self.path).parent)
        except OSError as exc:
            remove_created(self._created)
            raise os_error(self.path, exc) from None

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
        size = glb_size(len(self.key_frames) + int(mask.sum()) + 1, len(self.base), len(self.faces), self.normals)
        if size > GLB_LIMIT:
            self.abort()
            raise _too_large(self.path, first + t, len(self.base), size)
        if mask.any():
            self._pending = None
            try:
                self._write_targets(idx[mask], v[mask])
            except OSError as exc:
                self.abort()
                raise os_error(self.path, exc) from None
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
        """Drop everything; no file is written (and parent folders this writer created are removed)."""
        self._closed = True
        self._spool.close()
        remove_created(self._created)
        self._created = []

    def close(self) -> Path:
        """Write the ``.glb`` (atomically) and return its path."""
        if self._closed:
            raise OutputError("this GlbWriter is already closed")
        if not self.labels:
            self.abort()
            raise InputError("no frames were added; a glTF animation needs at least one frame")
        with abort_on_error(self.path, self.abort):
            if self._pending is not None:
                self._write_targets(np.array([self._pending[0]]), self._pending[1][None])
            path = self._write_file()
        self._created = []  # they hold the file now
        self.abort()
        return path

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
        if self.uv is not None:
            attrs["TEXCOORD_0"] = accessor(put(self.uv, _ARRAY_BUFFER), _FLOAT, n, "VEC2")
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
        # the keyframe times, then a key at frames / fps that holds the last frame for one frame period
        times = (np.asarray(self.key_frames + [len(self.labels)], dtype=np.float64) / self.fps).astype("<f4")
        if not (np.all(np.isfinite(times)) and np.all(np.diff(times) > 0)):
            raise InputError(f"glTF key times at {self.fps:g} fps are not finite and increasing in float32; "
                             "use a frame rate from 0.01 to 1000")
        t_acc = accessor(put(times), _FLOAT, k + 1, "SCALAR", min=[float(times[0])], max=[float(times[-1])])
        tail.extend(b"\0" * _pad4(len(tail)))
        w_off = bin_start + len(tail)
        w_len = (k + 1) * k * 4
        w_acc = accessor(view(w_off, w_len), _FLOAT, (k + 1) * k, "SCALAR")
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
            "buffers": [{"byteLength": w_off + w_len}],
        }
        js = json.dumps(gltf, separators=(",", ":")).encode()
        js += b" " * _pad4(len(js))
        bin_len = w_off + w_len
        bin_chunk = bin_len + _pad4(bin_len)
        total = 12 + 8 + len(js) + 8 + bin_chunk
        if total > GLB_LIMIT:
            raise _too_large(self.path, len(self.labels), n, total)
        with atomic_path(self.path) as tmp, open(tmp, "wb") as fh:
            fh.write(struct.pack("<III", _GLB_MAGIC, 2, total))
            fh.write(struct.pack("<II", len(js), _JSON_CHUNK) + js)
            fh.write(struct.pack("<II", bin_chunk, _BIN_CHUNK))
            self._spool.seek(0)
            shutil.copyfileobj(self._spool, fh, 1 << 20)
            fh.write(tail)
            for r0 in range(0, k + 1, _WEIGHT_ROWS):  # one-hot (k + 1, k) weights, rows at a time;
                rows = np.zeros((min(_WEIGHT_ROWS, k + 1 - r0), k), dtype="<f4")  # the hold key repeats the last
                rows[np.arange(len(rows)), np.minimum(r0 + np.arange(len(rows)), k - 1)] = 1.0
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
