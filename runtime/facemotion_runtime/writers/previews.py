"""The ``gif`` and ``png`` formats: rendered previews (:mod:`facemotion_runtime.preview`, ``[viz]`` extra).

A preview keeps a bounded subsample of the frames as they stream past (never the whole sequence) and
renders it at commit: a GIF of every ``step``-th frame at ``fps / step`` (at most :data:`PREVIEW_FPS`, so
it plays in real time; at most :data:`GIF_MAX_FRAMES` frames, the step grows for longer sequences), or a
PNG contact sheet of about ``2 * cols`` frames.
"""

from __future__ import annotations

import math

import numpy as np

from .. import preview
from .base import ChunkWriter, SequenceInfo

PREVIEW_FPS = 15.0  # GIF frame rate at most (a GIF's delays are in 10 ms steps; browsers floor short ones)
GIF_MAX_FRAMES = 450  # 30 s at 15 fps
SHEET_COLS = 6


class _Subsample:
    """Every ``step``-th frame of a stream; the step doubles whenever more than ``limit`` are kept."""

    def __init__(self, step: int, limit: int) -> None:
        self.step, self.limit, self.seen = max(1, step), max(2, limit), 0
        self.frames: list[np.ndarray] = []
        self.labels: list[str] = []

    def add(self, chunk) -> None:
        n = chunk.num_frames
        t = -(-self.seen // self.step) * self.step  # the first multiple of step at or after seen
        while t < self.seen + n:
            self.frames.append(np.array(chunk.vertices[t - self.seen]))
            self.labels.append(chunk.labels[t - self.seen])
            if len(self.frames) > self.limit:
                self.frames, self.labels, self.step = self.frames[::2], self.labels[::2], self.step * 2
            t = (t // self.step + 1) * self.step
        self.seen += n


class _PreviewWriter(ChunkWriter):
    def __init__(self, path, info: SequenceInfo, *, overwrite: bool = False) -> None:
        super().__init__(path, info, overwrite=overwrite)
        preview._viz()  # the [viz] extra is there, or one clear error before any work
        self._sample = _Subsample(*self._step_and_limit(info))

    def _step_and_limit(self, info: SequenceInfo) -> tuple[int, int]:
        raise NotImplementedError

    def _add(self, chunk) -> None:
        self._sample.add(chunk)

    def _abort(self) -> None:
        self._sample.frames.clear()


class GifWriter(_PreviewWriter):
    """An animated, looping GIF that plays in real time."""

    def _step_and_limit(self, info: SequenceInfo) -> tuple[int, int]:
        step = max(1, math.ceil(info.fps / PREVIEW_FPS))
        if info.frames:
            step = max(step, math.ceil(info.frames / GIF_MAX_FRAMES))
        return step, GIF_MAX_FRAMES

    def _commit(self) -> None:
        s = self._sample
        preview.save_gif(np.stack(s.frames), self.info.faces, self.path, fps=self.info.fps / s.step)


class SheetWriter(_PreviewWriter):
    """A PNG contact sheet of about ``2 * SHEET_COLS`` frames, each with its label."""

    def _step_and_limit(self, info: SequenceInfo) -> tuple[int, int]:
        step = max(1, math.ceil(info.frames / (2 * SHEET_COLS))) if info.frames else 1
        return step, 2 * SHEET_COLS

    def _commit(self) -> None:
        s = self._sample
        preview.contact_sheet(np.stack(s.frames), self.info.faces, self.path, cols=SHEET_COLS, step=1,
                              labels=s.labels)
