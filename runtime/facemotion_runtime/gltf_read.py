"""Read back a binary glTF written by facemotion (tests, tools): numpy arrays, metres.

Every ``.glb`` we write is one morph-target mesh and one weights animation, whatever the layout (one
target per frame, a compact basis, the 52 ARKit shapes; quantized or not), so one reader serves all:
:func:`read_glb` is :func:`~facemotion_runtime.morph_glb.read_morph_glb` with :meth:`GlbContents.frames`
giving the frames without the final hold key.
"""

from __future__ import annotations

import os

import numpy as np

from .morph_glb import MorphGlb, read_morph_glb


class GlbContents(MorphGlb):
    """A ``.glb`` written by facemotion, read back (metres): ``times`` has one key per frame and a final
    key at ``frames / fps`` that holds the last frame."""

    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Vertices ``(T, N, 3)`` of the frames (the final hold key is left out), metres."""
        last = len(self.times) - 1
        return super().frames(start, last if stop is None else min(stop, last))


def read_glb(path: str | os.PathLike) -> GlbContents:
    """Parse a single-mesh, single-animation ``.glb`` written by facemotion."""
    m = read_morph_glb(path)
    return GlbContents(m.gltf, m.base, m.faces, m.targets, m.times, m.weights)
