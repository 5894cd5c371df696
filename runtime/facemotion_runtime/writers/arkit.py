"""The ARKit and compact formats of the registry, on the writers of their own modules.

=============  ========  ===============================================================================
name           path      what it holds
=============  ========  ===============================================================================
``glb``        ``.glb``  :class:`~facemotion_runtime.compact_glb.CompactGlbWriter`: the sequence as a small
                         basis of morph targets (largest per-vertex error <= 0.05 mm) plus a weights
                         animation, ``KHR_mesh_quantization`` (the default ``.glb``)
``glb-frames`` ``.glb``  one morph target per frame (the earlier layout, :mod:`~.glb`)
``arkit-glb``  ``.glb``  :class:`~facemotion_runtime.arkit_glb.ArkitGlbWriter`: the face's 52 ARKit shapes
                         as morph targets, driven by the solved weights
``json``       ``.json`` :class:`~facemotion_runtime.arkit_files.ArkitJsonWriter`: names, fps, T x 52 weights
``csv``        ``.csv``  :class:`~facemotion_runtime.arkit_files.ArkitCsvWriter`: a Live Link Face take
=============  ========  ===============================================================================

Each adapter creates the parent folders it needs and removes them again if the output is abandoned
(:func:`~facemotion_runtime._atomic.prepare_parent`); the wrapped writers write a hidden temporary beside
the target and rename it into place.
"""

from __future__ import annotations

from .._atomic import prepare_parent, remove_created
from ..errors import OutputError
from .base import ChunkWriter, SequenceInfo

#: the largest per-vertex error a compact ``.glb`` may have (mm)
COMPACT_TOLERANCE_MM = 0.05


def _weights(chunk, path) -> object:
    w = getattr(chunk, "blendshapes", None)
    if w is None:
        raise OutputError(f"{path}: these models solve no ARKit weights; use a bundle with ARKit shapes "
                          "(e.g. the bundled default) or write a dense format (.glb, .npz)")
    return w


class _Wrapped(ChunkWriter):
    """A registry writer around a writer with ``add``/``close``/``abort``."""

    def __init__(self, path, info: SequenceInfo, *, overwrite: bool = False) -> None:
        super().__init__(path, info, overwrite=overwrite)
        self._created = prepare_parent(path)
        try:
            self._inner = self._open(info)
        except BaseException:
            remove_created(self._created)
            raise

    def _open(self, info: SequenceInfo):
        raise NotImplementedError

    def _commit(self) -> None:
        self._inner.close()

    def _abort(self) -> None:
        inner = getattr(self, "_inner", None)
        if inner is not None:
            inner.abort()
        remove_created(self._created)


class CompactGlbChunkWriter(_Wrapped):
    """The default ``.glb``: an SVD basis of the displacements from ``info.base`` plus weights."""

    def _open(self, info: SequenceInfo):
        from ..compact_glb import CompactGlbWriter

        return CompactGlbWriter(self.path, info.faces, base=info.base, fps=info.fps, units=info.units,
                                tolerance_mm=COMPACT_TOLERANCE_MM, quantize=True,
                                landmark_indices=info.landmark_indices, uv=info.uv)

    def _add(self, chunk) -> None:
        self._inner.add(chunk.vertices, chunk.labels)


class ArkitGlbChunkWriter(_Wrapped):
    """The face's 52 ARKit shapes as morph targets, played by the solved weights."""

    def _open(self, info: SequenceInfo):
        from ..arkit_glb import ArkitGlbWriter

        if info.arkit_shapes is None or info.base is None:
            raise OutputError(f"{self.path}: an ARKit .glb needs the face's ARKit shapes, which these models "
                              "do not have; write format glb (dense) instead")
        return ArkitGlbWriter(self.path, info.faces, base=info.base, deltas=info.arkit_shapes, fps=info.fps,
                              units=info.units, quantize=True, landmark_indices=info.landmark_indices,
                              uv=info.uv)

    def _add(self, chunk) -> None:
        self._inner.add(_weights(chunk, self.path), chunk.labels)


class ArkitJsonChunkWriter(_Wrapped):
    """ARKit weights as JSON."""

    def _open(self, info: SequenceInfo):
        from ..arkit_files import ArkitJsonWriter

        return ArkitJsonWriter(self.path, fps=info.fps)

    def _add(self, chunk) -> None:
        self._inner.add(_weights(chunk, self.path), chunk.labels)


class ArkitCsvChunkWriter(_Wrapped):
    """ARKit weights as a Live Link Face take (CSV)."""

    def _open(self, info: SequenceInfo):
        from ..arkit_files import ArkitCsvWriter

        return ArkitCsvWriter(self.path, fps=info.fps)

    def _add(self, chunk) -> None:
        self._inner.add(_weights(chunk, self.path))
