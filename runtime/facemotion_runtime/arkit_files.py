"""ARKit blendshape weight files: ``.json`` and Live Link Face ``.csv`` (numpy and the standard library).

Weights are ``(T, 52)`` float32, column ``i`` the weight of ``ARKIT_NAMES[i]`` (Apple's order, see
:mod:`facemotion_runtime.arkit_names`).

JSON
    ``{"format": "facemotion-arkit", "version": 1, "fps": 30.0, "names": [52 names], "weights": [[52] x T]}``.

CSV (Live Link Face take layout)
    The layout of the CSV files Epic's Live Link Face iOS app saves with a take, which Unreal's
    LiveLinkFaceImporter plugin, MotionBuilder and Blender tooling import:

    * 63 columns: ``Timecode,BlendShapeCount``, the 52 curves in PascalCase, then the 9 head and eye
      rotation curves ``HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,LeftEyePitch,LeftEyeRoll,RightEyeYaw,
      RightEyePitch,RightEyeRoll`` (written as 0: facemotion does not move the head or the eyeballs).
      The 52 curves are in Live Link Face's order, which is Apple's except ``JawRight`` before ``JawLeft``
      and ``MouthRight`` before ``MouthLeft`` (see :data:`LLF_CURVES`).
    * ``BlendShapeCount`` is the number of value columns, 61.
    * ``Timecode`` is ``HH:MM:SS:FF.mmm``: hours, minutes, seconds, the frame within the second and
      the sub-frame in thousandths of a frame. Unreal's importer reads ``FF.mmm`` as a fractional frame
      number and infers the timecode rate (30 or 60 fps) from the largest frame number it sees (above
      30 means 60). Files are written at 30 or 60 fps timecode (:func:`timecode_rate`), and a frame at
      ``t = i / fps`` gets the timecode of ``start + t``.

    Sources: the header list ``LIVE_LINK_FACE_HEADER`` in ``bpylivelinkface.py`` of
    github.com/nmfisher/blender_livelinkface (commit 08de0377), and Epic's Live Link Face importer
    (``LiveLinkFaceImporterFactory.cpp`` in the Unreal Engine's LiveLinkFaceImporter plugin: the
    ``Timecode``/``BlendShapeCount`` first columns, the ``hh:mm:ss:frame.zzz`` timecode parsed as a
    fractional frame, 30/60 fps inference). Epic's ``ARFaceBlendShape`` enum numbers the 52 curves in
    Apple's order (HeadYaw = 52), which :data:`ARKIT_NAMES` follows.

Writers (:class:`ArkitJsonWriter`, :class:`ArkitCsvWriter`) stream chunks and commit atomically;
:func:`write_arkit_json` / :func:`write_arkit_csv` write a whole array; the readers return
``(weights, fps)`` in Apple's order.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path

import numpy as np

from ._atomic import ClosingWriter, atomic_path
from .arkit_names import ARKIT_INDEX, ARKIT_NAMES
from .errors import InputError, OutputError

JSON_FORMAT = "facemotion-arkit"


def _pascal(name: str) -> str:
    return name[0].upper() + name[1:]


_LLF_SWAPS = {"jawLeft": "jawRight", "jawRight": "jawLeft", "mouthLeft": "mouthRight", "mouthRight": "mouthLeft"}
LLF_CURVES: tuple[str, ...] = tuple(_pascal(_LLF_SWAPS.get(n, n)) for n in ARKIT_NAMES)
"""The 52 curve columns of a Live Link Face CSV, in its order."""
LLF_ROTATIONS: tuple[str, ...] = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
                                  "RightEyeYaw", "RightEyePitch", "RightEyeRoll")
LLF_COLUMNS: tuple[str, ...] = ("Timecode", "BlendShapeCount") + LLF_CURVES + LLF_ROTATIONS
LLF_BLENDSHAPE_COUNT = len(LLF_CURVES) + len(LLF_ROTATIONS)  # 61
LLF_TO_ARKIT = np.array([ARKIT_INDEX[n[0].lower() + n[1:]] for n in LLF_CURVES])  # LLF column j -> Apple index


def check_weights(weights, where: str = "ARKit weights") -> np.ndarray:
    """``(T, 52)`` finite float32 weights (one ``(52,)`` frame is accepted)."""
    w = np.asarray(weights, dtype=np.float32)
    if w.ndim == 1:
        w = w[None]
    if w.ndim != 2 or w.shape[1] != len(ARKIT_NAMES):
        raise InputError(f"{where} must have shape (T, {len(ARKIT_NAMES)}), got {w.shape}")
    if not np.all(np.isfinite(w)):
        raise InputError(f"{where} hold NaN or inf; fix the weights before writing")
    return w


def _chunk_weights(chunk) -> np.ndarray:
    """A chunk's weights: a Sequence-like object with ``.blendshapes``, or an array."""
    w = getattr(chunk, "blendshapes", chunk)
    if w is None:
        raise InputError("this chunk has no ARKit blendshape weights; use a model that solves them")
    return check_weights(w)


def timecode_rate(fps: float) -> int:
    """The Live Link Face timecode rate for a sequence at ``fps``: 30 for fps <= 30, else 60."""
    return 30 if fps <= 30 else 60


def llf_timecodes(first_frame: int, count: int, fps: float, start: float = 0.0) -> list[str]:
    """Timecodes ``HH:MM:SS:FF.mmm`` of frames ``first_frame ...`` at ``fps`` (seconds from ``start``)."""
    rate = timecode_rate(fps)
    t = start + np.arange(first_frame, first_frame + count, dtype=np.float64) / fps
    milli_frames = np.round(t * rate * 1000.0).astype(np.int64)  # in thousandths of a timecode frame
    whole_frames, sub = np.divmod(milli_frames, 1000)
    seconds, ff = np.divmod(whole_frames, rate)
    hh, rem = np.divmod(seconds, 3600)
    mm, ss = np.divmod(rem, 60)
    return [f"{h:02d}:{m:02d}:{s:02d}:{f:02d}.{u:03d}" for h, m, s, f, u in zip(hh, mm, ss, ff, sub)]


def parse_llf_timecode(code: str, rate: int) -> float:
    """Seconds of a ``HH:MM:SS:FF.mmm`` timecode at ``rate`` frames per second (as Unreal reads it)."""
    parts = code.strip().split(":")
    if len(parts) != 4:
        raise InputError(f"timecode '{code}' is not HH:MM:SS:FF.mmm")
    try:
        h, m, s, f = int(parts[0]), int(parts[1]), int(parts[2]), float(parts[3])
    except ValueError:
        raise InputError(f"timecode '{code}' is not HH:MM:SS:FF.mmm") from None
    return h * 3600 + m * 60 + s + f / rate


class _ChunkFile(ClosingWriter):
    """A text file written chunk by chunk into a temporary sibling, renamed on :meth:`close`."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._ctx = atomic_path(self.path)
        self._tmp = self._ctx.__enter__()
        self._fh = open(self._tmp, "w", encoding="utf-8", newline="")
        self.frames = 0
        self._closed = False

    def _write(self, text: str) -> None:
        try:
            self._fh.write(text)
        except OSError as exc:
            self.abort()
            raise OutputError(f"cannot write {self.path}: {exc.strerror}; choose a writable path") from None

    def __del__(self) -> None:  # a writer dropped without close() leaves no temporary file behind
        try:
            self.abort()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _finish(self) -> None:  # the closing text of the format
        pass

    def close(self) -> Path:
        """Finish the file and move it into place; return its path."""
        if self._closed:
            raise OutputError(f"this writer of {self.path} is already closed")
        if self.frames == 0:
            self.abort()
            raise InputError(f"no frames were added to {self.path}; add at least one frame of weights")
        self._finish()
        self._fh.close()
        self._closed = True
        self._ctx.__exit__(None, None, None)
        return self.path

    def abort(self) -> None:
        """Drop the file: nothing is left behind."""
        if self._closed:
            return
        self._closed = True
        self._fh.close()
        self._ctx.__exit__(OutputError, OutputError("aborted"), None)


class ArkitJsonWriter(_ChunkFile):
    """Stream ``(t, 52)`` weight chunks into a facemotion ARKit ``.json`` (names, fps, T x 52 weights)."""

    def __init__(self, path: str | os.PathLike, *, fps: float = 30.0, labels: bool = True) -> None:
        if not fps > 0:
            raise InputError(f"fps must be > 0, got {fps}")
        super().__init__(path)
        self.fps = float(fps)
        self._labels: list[str] | None = [] if labels else None
        self._write(json.dumps({"format": JSON_FORMAT, "version": 1, "fps": self.fps,
                                "names": list(ARKIT_NAMES)})[:-1] + ', "weights": [')

    def add(self, chunk, labels: list[str] | None = None) -> None:
        """Append a chunk: ``(t, 52)`` weights or a Sequence with ``.blendshapes`` (and ``.labels``)."""
        if self._closed:
            raise OutputError("this writer is closed; create a new one")
        w = _chunk_weights(chunk)
        labels = getattr(chunk, "labels", None) if labels is None else labels
        rows = ",\n".join("[" + ",".join(f"{x:.7g}" for x in row) + "]" for row in w.tolist())
        self._write((",\n" if self.frames else "\n") + rows)
        if self._labels is not None:
            self._labels.extend([str(s) for s in labels] if labels is not None else [""] * len(w))
        self.frames += len(w)

    def _finish(self) -> None:
        tail = "\n]"
        if self._labels is not None and any(self._labels):
            tail += ', "labels": ' + json.dumps(self._labels)
        self._write(tail + f', "num_frames": {self.frames}}}\n')


class ArkitCsvWriter(_ChunkFile):
    """Stream ``(t, 52)`` weight chunks into a Live Link Face take ``.csv`` (see the module notes)."""

    def __init__(self, path: str | os.PathLike, *, fps: float = 30.0, start: float = 0.0) -> None:
        if not fps > 0:
            raise InputError(f"fps must be > 0, got {fps}")
        super().__init__(path)
        self.fps, self.start = float(fps), float(start)
        self._write(",".join(LLF_COLUMNS) + "\n")

    def add(self, chunk) -> None:
        """Append a chunk: ``(t, 52)`` weights or a Sequence with ``.blendshapes``."""
        if self._closed:
            raise OutputError("this writer is closed; create a new one")
        w = _chunk_weights(chunk)[:, LLF_TO_ARKIT]
        codes = llf_timecodes(self.frames, len(w), self.fps, self.start)
        zeros = ",0" * len(LLF_ROTATIONS)
        body = io.StringIO()
        for code, row in zip(codes, w.tolist()):
            body.write(f"{code},{LLF_BLENDSHAPE_COUNT}," + ",".join(f"{x:.8f}" for x in row) + zeros + "\n")
        self._write(body.getvalue())
        self.frames += len(w)


def write_arkit_json(path: str | os.PathLike, weights, fps: float = 30.0, labels: list[str] | None = None) -> Path:
    """Write ``(T, 52)`` weights as a facemotion ARKit ``.json``."""
    with ArkitJsonWriter(path, fps=fps) as w:
        w.add(weights, labels)
    return Path(path)


def write_arkit_csv(path: str | os.PathLike, weights, fps: float = 30.0, start: float = 0.0) -> Path:
    """Write ``(T, 52)`` weights as a Live Link Face take ``.csv``."""
    with ArkitCsvWriter(path, fps=fps, start=start) as w:
        w.add(weights)
    return Path(path)


def read_arkit_json(path: str | os.PathLike) -> tuple[np.ndarray, float]:
    """``(weights (T, 52) in Apple's order, fps)`` of a facemotion ARKit ``.json``."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
        names, fps, rows = doc["names"], float(doc["fps"]), doc["weights"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path} is not a facemotion ARKit .json ({exc}); write it with write_arkit_json") from None
    w = np.asarray(rows, dtype=np.float32).reshape(len(rows), len(names))
    out = np.zeros((len(w), len(ARKIT_NAMES)), dtype=np.float32)
    for j, name in enumerate(names):
        if name in ARKIT_INDEX:
            out[:, ARKIT_INDEX[name]] = w[:, j]
    return out, fps


def read_arkit_csv(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """``(weights (T, 52) in Apple's order, times (T,) seconds)`` of a Live Link Face ``.csv``."""
    try:
        rows = list(csv.reader(Path(path).read_text(encoding="utf-8").splitlines()))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}") from None
    if len(rows) < 2 or rows[0][:2] != ["Timecode", "BlendShapeCount"]:
        raise InputError(f"{path} is not a Live Link Face CSV (first columns must be Timecode,BlendShapeCount)")
    header = rows[0]
    cols = {name[0].lower() + name[1:]: j for j, name in enumerate(header)}
    body = [r for r in rows[1:] if r]
    values = np.asarray([[float(x) for x in r[2:]] for r in body], dtype=np.float32)
    out = np.zeros((len(body), len(ARKIT_NAMES)), dtype=np.float32)
    for i, name in enumerate(ARKIT_NAMES):
        if name in cols:
            out[:, i] = values[:, cols[name] - 2]
    frame_numbers = [float(r[0].split(":")[-1]) if r[0].count(":") == 3 else 0.0 for r in body]
    rate = 60 if max(frame_numbers) > 30 else 30  # as Unreal's importer infers it
    times = np.asarray([parse_llf_timecode(r[0], rate) for r in body])
    return out, times
