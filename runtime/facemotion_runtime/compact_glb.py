"""Compact dense ``.glb``: any dense sequence as a small basis of morph targets plus a weights animation.

The displacements ``D`` (T x 3N) of the frames from the base are written as ``D ~ W V``: ``V`` the top
right singular vectors of ``D`` (K morph targets) and ``W`` (T x K) the weights animation, with the rank
``K`` the smallest for which the **largest per-vertex error over every frame** stays within
``tolerance_mm`` (default 0.05 mm), measured on what the file stores (quantization included).

Bounded memory, two passes over a spool:

1. :meth:`CompactGlbWriter.add` spools each chunk's displacements (float32) to a hidden temporary file
   next to the output and folds them into an incremental SVD (:class:`IncrementalBasis`: the Gram of the
   retained rows and the new ones, an eigen-decomposition of at most ``(max_rank + block)`` squared, the
   rows truncated to ``max_rank`` and updated in place a block of columns at a time): memory is the
   retained rows (``rank x 3N`` float32), one pending block (``max(64, rank)`` frames) and temporaries
   of about a megabyte, whatever the sequence length -- no float64 copy of a frame block.
2. :meth:`~CompactGlbWriter.close` reads the spool back block by block: it projects it on the basis
   (``W = D V^T``), picks the rank by bisection per block (the feasible rank only grows), checks what the
   file will store (quantized, if asked) on every frame and writes it (:mod:`facemotion_runtime.morph_glb`),
   holding the basis, the targets as stored (int16 when quantized) and as decoded, and 64-frame blocks.

Every weight lies in [0, 1] (Blender clamps negative shape-key values): each target's weight range is
mapped onto [0, 1], the base absorbs the offset and ``mesh.weights`` restores the neutral at rest.
The one-target-per-frame layout of
:class:`facemotion_runtime.gltf.GlbWriter` stays available (``layout="per_frame"``).
:func:`estimate_compact_glb_bytes` sizes a file before the work (worst case: rank ``min(T, max_rank)``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._atomic import ClosingWriter
from .errors import InputError, OutputError
from .glb_io import AtomicSpool
from .gltf import NORMAL_MODES, UNIT_TO_METRES, GlbWriter, vertex_normals
from .morph_glb import quantize_morph, write_morph_glb

LAYOUTS = ("basis", "per_frame")
DEFAULT_MAX_RANK = 256
_BLOCK = 256  # at most this many frames are folded into the incremental SVD at once
_MIN_FOLD = 64  # ... and at least this many: a fold takes max(_MIN_FOLD, rank) rows, at most _BLOCK
_READ = 64  # frames read back from the spool at once (the second pass)
_STEP_BYTES = 1 << 20  # the basis update's temporaries: about this many bytes each (a block of columns)
_SUBTRACT = 16  # frames whose displacements are formed at once in add()
_TARGETS = 8  # basis rows per step when the file's targets are formed


class IncrementalBasis:
    """Top right singular vectors of a matrix fed row block by row block (rank <= ``max_rank``).

    Rows are kept in ``dtype`` (the input's; the writer's are float32: rounding far below its tolerance,
    which it measures on what it stores); each fold's Gram and eigen-decomposition are float64. Memory
    (:attr:`nbytes`): the retained rows (``rank`` x ``dim``, updated in place column block by column block
    in one buffer of ``max_rank`` rows, never copied as the rank grows: rows not yet written are not
    mapped by the OS), one pending block (in one buffer of ``block`` rows) and temporaries of about
    :data:`_STEP_BYTES` each (a block of columns) -- never a copy of either. A fold takes
    ``max(_MIN_FOLD, rank)`` rows (at most ``block``): a low-rank sequence keeps a small pending block,
    a high-rank one folds as many rows as it retains (the truncation to ``max_rank`` loses little).
    """

    def __init__(self, dim: int, max_rank: int = DEFAULT_MAX_RANK, block: int = _BLOCK,
                 dtype=np.float64) -> None:
        self.dim, self.max_rank, self.block = dim, int(max_rank), int(block)
        self._store = np.zeros((0, dim), dtype)  # max_rank rows once folding starts; the first ``_rank`` are B = S V^T
        self._rank = 0
        self.s2 = np.zeros(0)
        self._dtype = dtype
        self._buffer: np.ndarray | None = None  # ``block`` rows; the pending ones are its first ``_fold_rows``
        self._fold_rows = min(self.block, _MIN_FOLD)
        self._pending_rows = 0
        self.dropped = 0.0  # sum of the squared singular values truncated away

    @property
    def rows(self) -> np.ndarray:
        """The retained rows ``B = S V^T`` (orthogonal, norms the singular values)."""
        return self._store[:self._rank]

    @property
    def nbytes(self) -> int:
        """Bytes of the basis's own buffers in use (the retained rows and the pending block)."""
        return (self._rank + (0 if self._buffer is None else self._fold_rows)) * self.dim * self._store.itemsize

    def add(self, rows: np.ndarray) -> None:
        rows = np.asarray(rows).reshape(-1, self.dim)
        while len(rows):
            if self._buffer is None:
                self._buffer = np.empty((self.block, self.dim), self._dtype)
            n = min(len(rows), self._fold_rows - self._pending_rows)
            self._buffer[self._pending_rows:self._pending_rows + n] = rows[:n]
            self._pending_rows += n
            rows = rows[n:]
            if self._pending_rows == self._fold_rows:
                self._fold()
                # the rank grew: fold more rows at once
                self._fold_rows = max(self._fold_rows, min(self.block, max(_MIN_FOLD, self._rank)))

    def _columns(self, rows: int):
        """Column blocks whose temporaries of ``rows`` float64 rows hold about :data:`_STEP_BYTES` each."""
        step = max(256, _STEP_BYTES // (8 * max(rows, 1)))
        return [slice(j, j + step) for j in range(0, self.dim, step)]

    def _fold(self) -> None:
        if not self._pending_rows:
            return
        c, b = self._buffer[:self._pending_rows], self.rows
        r, m = len(b), len(c)
        # float32 rows are orthogonal only to ~1e-8 of s2: diag(s2) would add spurious components of ~1e-4
        # of the top singular value, so their Gram as stored is used
        exact = self._store.dtype != np.float64
        bc, cc, bb = np.zeros((r, m)), np.zeros((m, m)), np.zeros((r, r))
        for cols in self._columns(max(r, m)):  # the Gram of [B; C], a column block at a time
            cj = c[:, cols].astype(np.float64)
            bj = b[:, cols].astype(np.float64, copy=False)
            bc += bj @ cj.T
            cc += cj @ cj.T
            if exact:
                bb += bj @ bj.T
        g = np.empty((r + m,) * 2)
        g[:r, :r] = bb if exact else np.diag(self.s2)
        g[:r, r:], g[r:, :r] = bc, bc.T
        g[r:, r:] = cc
        lam, q = np.linalg.eigh(g)
        lam, q = lam[::-1], q[:, ::-1]
        keep = int(np.count_nonzero(lam > max(lam[0], 0.0) * 1e-13))
        keep = min(keep, self.max_rank)
        self.dropped += float(np.clip(lam[keep:], 0, None).sum())
        qb, qc = np.ascontiguousarray(q[:r, :keep].T), np.ascontiguousarray(q[r:, :keep].T)
        # each column block of the new rows depends on the same columns only: update in place
        if len(self._store) < keep:  # the first fold: room for max_rank rows, touched as the rank grows
            self._store = np.empty((self.max_rank, self.dim), self._store.dtype)
        dst = self._store
        for cols in self._columns(max(r, m, keep)):
            dst[:keep, cols] = qb @ b[:, cols].astype(np.float64, copy=False) + qc @ c[:, cols].astype(np.float64)
        self._rank = keep
        self._pending_rows = 0
        self.s2 = np.clip(lam[:keep], 0, None)

    def basis(self, dtype=np.float64, final: bool = False) -> np.ndarray:
        """Orthonormal rows ``V`` (r, dim), by decreasing singular value, as ``dtype``; ``final``: the basis
        is not fed again, so the rows are normalised in place (no copy where ``dtype`` is the rows')."""
        self._fold()
        if not self._rank:
            return np.zeros((0, self.dim), dtype)
        rows = self.rows  # orthogonal by construction (to rounding): normalising them is enough
        norms = np.linalg.norm(rows, axis=1, keepdims=True).clip(1e-300)
        if final:
            rows /= norms.astype(rows.dtype)
            self.release()
            return rows.astype(dtype, copy=False)
        return (rows / norms).astype(dtype, copy=False)

    def release(self) -> None:
        """Free the buffers (the basis is final)."""
        self._store, self._rank, self._buffer = np.zeros((0, self.dim), self._dtype), 0, None


def _block_error(c: np.ndarray, w: np.ndarray, v: np.ndarray, offset: np.ndarray | None = None) -> float:
    """Largest per-vertex error of ``c + offset ~ w v`` (rows are frames of N x 3 coordinates); one
    temporary of ``c``'s size."""
    if not len(c):
        return 0.0
    r = w @ v  # (t, 3N); zeros for rank 0
    r -= c
    if offset is not None:
        r -= offset
    np.square(r, out=r)
    return float(np.sqrt(r.reshape(len(r), -1, 3).sum(-1).max()))


def _smallest_rank(c, w, v, lo: int, tol: float) -> int:
    """Smallest rank ``k >= lo`` whose error on this block is within ``tol`` (bisection; ``len(v)`` if none)."""
    hi = len(v)
    if _block_error(c, w[:, :lo], v[:lo]) <= tol:
        return lo
    while lo < hi:
        mid = (lo + hi) // 2
        if _block_error(c, w[:, :mid], v[:mid]) <= tol:
            hi = mid
        else:
            lo = mid + 1
    return hi


class CompactGlbWriter(ClosingWriter):
    """Stream a dense sequence into a compact ``.glb`` (a morph-target basis plus weights).

    ``faces`` (F, 3); ``base`` (N, 3) in ``units`` (default: the first frame added). Frames come through
    :meth:`add` as ``(t, N, 3)`` arrays or Sequence chunks. ``tolerance_mm`` bounds the largest
    per-vertex error; ``max_rank`` caps the basis (if the tolerance is not reached at the cap the file
    is written at the cap and :attr:`max_error_mm` says what was reached). ``quantize`` uses
    ``KHR_mesh_quantization``. After :meth:`close`: :attr:`rank`, :attr:`max_error_mm`.
    """

    def __init__(self, path: str | os.PathLike, faces: np.ndarray, *, base: np.ndarray | None = None,
                 fps: float = 30.0, units: str = "mm", normals: str | None = "base",
                 tolerance_mm: float = 0.05, max_rank: int = DEFAULT_MAX_RANK, quantize: bool = False,
                 layout: str = "basis", landmark_indices: np.ndarray | None = None, name: str = "face",
                 uv: np.ndarray | None = None) -> None:
        if layout not in LAYOUTS:
            raise InputError(f"unknown .glb layout '{layout}'; use one of {LAYOUTS}")
        if units not in UNIT_TO_METRES:
            raise InputError(f"unknown units '{units}'; use one of {sorted(UNIT_TO_METRES)}")
        if normals not in NORMAL_MODES or (layout == "basis" and normals == "animated"):
            raise InputError(f"normals must be 'base' or None for a compact .glb, got {normals!r}")
        if not fps > 0 or not tolerance_mm > 0 or max_rank < 1:
            raise InputError(f"fps and tolerance_mm must be > 0 and max_rank >= 1 "
                             f"(got {fps}, {tolerance_mm}, {max_rank})")
        self.path, self.fps, self.units, self.layout, self.name = Path(path), float(fps), units, layout, name
        self.faces = np.asarray(faces, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"faces must be (F, 3) triangles, got {self.faces.shape}")
        self.normals, self.quantize, self.max_rank = normals, bool(quantize), int(max_rank)
        self.tolerance = tolerance_mm * 1e-3 / UNIT_TO_METRES[units]  # in the frames' units
        self.landmark_indices = None if landmark_indices is None else np.asarray(landmark_indices)
        self.uv = uv  # per-vertex texture coordinates (N, 2), written as TEXCOORD_0
        self.base = None
        if base is not None:
            self.base = self._check(np.asarray(base)[None])[0].astype(np.float64)
        self.labels: list[str] = []
        self.rank: int | None = None
        self.max_error_mm: float | None = None
        self._closed = False
        self._dense = None
        if layout == "per_frame":
            self._dense = GlbWriter(path, faces, base=base, fps=fps, units=units, normals=normals,
                                    landmark_indices=landmark_indices, name=name, uv=uv)
            return
        self._spool = AtomicSpool(self.path)
        self._svd: IncrementalBasis | None = None

    def _check(self, v: np.ndarray) -> np.ndarray:
        v = np.asarray(v)
        v = v if v.dtype in (np.float32, np.float64) else v.astype(np.float64)
        n = None if self.base is None else len(self.base)
        if v.ndim != 3 or v.shape[-1] != 3 or (n is not None and v.shape[1] != n):
            raise InputError(f"frames must have shape {'(t, N, 3)' if n is None else f'(t, {n}, 3)'}, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError("frames hold NaN or inf coordinates")
        if self.faces.max() >= v.shape[1]:
            raise InputError(f"faces point past the {v.shape[1]} vertices of the frames")
        return v

    def add(self, chunk, labels: list[str] | None = None) -> None:
        """Append frames: ``(t, N, 3)`` / ``(N, 3)`` in ``units``, or a Sequence chunk (its vertices, labels)."""
        if self._closed:
            raise OutputError("this CompactGlbWriter is closed; create a new one")
        v = np.asarray(getattr(chunk, "vertices", chunk))
        labels = getattr(chunk, "labels", None) if labels is None else labels
        v = v[None] if v.ndim == 2 else v
        labels = [""] * len(v) if labels is None else [str(s) for s in labels]
        if len(labels) != len(v):
            raise InputError(f"{len(v)} frames but {len(labels)} labels")
        if self._dense is not None:
            self._dense.add(v, labels)
            self.labels.extend(labels)
            return
        v = self._check(v)
        if self.base is None:
            self.base = v[0].astype(np.float64)
        if self._svd is None:
            self._svd = IncrementalBasis(3 * len(self.base), self.max_rank, dtype=np.float32)
        for i in range(0, len(v), _SUBTRACT):  # float64 differences of a few frames at a time, kept as float32
            d = np.subtract(v[i:i + _SUBTRACT], self.base, dtype=np.float64).astype(np.float32)
            d = d.reshape(len(d), -1)
            self._spool.write(d)
            self._svd.add(d)
        self.labels.extend(labels)

    def abort(self) -> None:
        """Drop everything (the spool included); no file is written."""
        if self._closed:
            return
        self._closed = True
        if self._dense is not None:
            self._dense.abort()
        else:
            self._spool.close()

    def __del__(self) -> None:  # a writer dropped without close() leaves no temporary file behind
        try:
            self.abort()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def close(self) -> Path:
        """Choose the rank, write the ``.glb`` atomically and return its path."""
        if self._closed:
            raise OutputError("this CompactGlbWriter is already closed")
        if not self.labels:
            self.abort()
            raise InputError("no frames were added; a glTF animation needs at least one frame")
        if self._dense is not None:
            self._closed = True
            self.rank, self.max_error_mm = len(self.labels), 0.0
            return self._dense.close()
        try:
            return self._write()
        finally:
            self.abort()

    # -- the second pass ---------------------------------------------------------------------------
    def _blocks(self):
        """Spooled displacements (frame units, from the unquantized base) block by block."""
        return self._spool.read_rows((3 * len(self.base),), "<f4", _READ)

    def _representation(self, v: np.ndarray, w: np.ndarray, k: int):
        """What the file stores at rank ``k``, and the same decoded in frame units for the error check.

        Weights are mapped onto [0, 1] per target (``w' = (w - lo) / span``; Blender clamps negative shape
        key values), the targets carry ``span`` and the base absorbs ``lo``: ``base' = base + lo V``;
        ``mesh.weights`` ``= -lo / span`` shows the base itself at rest.
        """
        scale = UNIT_TO_METRES[self.units]
        n = len(self.base)
        lo, hi = w[:, :k].min(0), w[:, :k].max(0)
        span = np.where(hi - lo > 0, hi - lo, 1.0).astype(np.float32)
        steps = [slice(j, min(j + _TARGETS, k)) for j in range(0, k, _TARGETS)]  # float64 temporaries of a few rows
        shift = sum(lo[j].astype(np.float64) @ v[j].astype(np.float64) for j in steps)
        base_m = (self.base.reshape(-1) + shift).reshape(n, 3) * scale
        targets = v[:k] * span[:, None]
        targets *= np.float32(scale)
        targets = targets.reshape(k, n, 3)
        weights = ((w[:, :k] - lo) / span).astype(np.float32)
        rep = {"base": base_m, "targets": targets, "weights": weights, "rest": -lo / span, "quantized": None}
        if self.quantize:
            qm = quantize_morph(base_m, targets, weights)
            rep["quantized"], rep["targets"] = qm, None  # the file holds qm's int16 targets only
            del targets
            base_s, w_s = qm.base_metres(), qm.weights_decoded()
        else:
            base_s, w_s = base_m.astype(np.float32), weights
        offset = (self.base - np.asarray(base_s, np.float64) / scale).reshape(-1).astype(np.float32)
        stored_t = np.empty((k, 3 * n), np.float32)  # what a reader decodes, in frame units
        for j in steps:
            t_s = qm.targets_metres(j.start, j.stop) if self.quantize else targets[j]
            stored_t[j] = (np.asarray(t_s, np.float64) / scale).reshape(len(stored_t[j]), -1)
        return rep, offset, stored_t, np.asarray(w_s, np.float32)

    def _error(self, offset, stored_t, stored_w) -> float:
        """Largest per-vertex error over every frame (frame units) of the stored representation."""
        return max(_block_error(c, stored_w[i:i + len(c)], stored_t, offset)
                   for i, c in zip(range(0, len(stored_w), _READ), self._blocks()))

    def _write(self) -> Path:
        scale = UNIT_TO_METRES[self.units]
        n = len(self.base)
        v = self._svd.basis(np.float32, final=True)  # (r, 3N) orthonormal rows, frame units
        if len(v) == 0:  # a still sequence: one zero target keeps the animation well-formed
            v = np.zeros((1, 3 * n), np.float32)
        w_all = np.concatenate([c @ v.T for c in self._blocks()], 0)
        rank = 0
        for i, c in zip(range(0, len(w_all), _READ), self._blocks()):  # bisect per block; the rank only grows
            rank = _smallest_rank(c, w_all[i:i + len(c)], v, rank, self.tolerance)
        rank = max(rank, 1)
        while True:  # check what the file will store, on every frame
            rep = stored_t = None  # the previous rank's arrays go before the next rank's are formed
            rep, offset, stored_t, stored_w = self._representation(v, w_all, rank)
            err = self._error(offset, stored_t, stored_w)
            if err <= self.tolerance or rank >= len(v):
                break
            rank = min(len(v), rank + max(1, rank // 64))  # rounding and quantization: a few more
        self.rank, self.max_error_mm = rank, err * scale * 1e3
        del v, stored_t  # only the file's own arrays (rep) stay for the write
        normals = None if self.normals is None else vertex_normals(self.base * scale, self.faces)
        extras = {} if self.landmark_indices is None else {"landmark_indices": self.landmark_indices.tolist()}
        return write_morph_glb(
            self.path, base=rep["base"], faces=self.faces, targets=rep["targets"], weights=rep["weights"],
            fps=self.fps, target_names=[f"basis_{j:03d}" for j in range(rank)], normals=normals,
            quantize=self.quantize, quantized=rep["quantized"], default_weights=rep["rest"], name=self.name,
            mesh_extras=extras, uv=self.uv,
            asset_extras={"units": "metres", "source_units": self.units,
                          "note": f"coordinates converted from {self.units} to metres"},
            scene_extras={"fps": self.fps, "num_frames": len(self.labels), "labels": self.labels,
                          "layout": "svd_basis", "rank": self.rank, "max_error_mm": self.max_error_mm,
                          "tolerance_mm": self.tolerance * scale * 1e3,
                          "note": "the mesh's rest weights (mesh.weights) show the neutral base"})


def write_compact_glb(sequence, path: str | os.PathLike, *, base: np.ndarray | None = None, **kwargs) -> Path:
    """Write a :class:`~facemotion_runtime.sequence.Sequence` as a compact ``.glb`` (see the module notes)."""
    with CompactGlbWriter(path, sequence.faces, base=base, fps=sequence.fps, units=sequence.units,
                          landmark_indices=sequence.landmark_indices, **kwargs) as w:
        for i in range(0, sequence.num_frames, _READ):
            w.add(sequence.vertices[i:i + _READ], sequence.labels[i:i + _READ])
    return Path(path)


def estimate_compact_glb_bytes(num_vertices: int, num_faces: int, num_frames: int, *, rank: int | None = None,
                               max_rank: int = DEFAULT_MAX_RANK, quantize: bool = False,
                               normals: bool = True) -> int:
    """Bytes of a compact ``.glb`` (JSON excluded): worst-case rank ``min(T, max_rank)`` unless given."""
    k = max(1, min(num_frames, max_rank) if rank is None else rank)
    vertex = 8 if quantize else 12
    mesh = num_vertices * vertex + (num_vertices * 12 if normals else 0)
    mesh += num_faces * 3 * (2 if num_vertices <= 65535 else 4)
    return int(mesh + k * num_vertices * vertex + (num_frames + 1) * k * (2 if quantize else 4) + (num_frames + 1) * 4)
