"""The ``glb`` format: binary glTF 2.0, one morph target per frame (:class:`~facemotion_runtime.gltf.GlbWriter`).

The rest mesh is ``info.base`` (e.g. the neutral face; default: the first frame). With ``info.frames``
known, a file over the GLB format's 4 GiB limit is refused when the writer opens, before any work.
"""

from __future__ import annotations

from ..gltf import GlbWriter
from .base import ChunkWriter, SequenceInfo

_SLICE = 64  # frames converted at once (the writer works in float64 metres)


class GlbChunkWriter(ChunkWriter):
    """Stream chunks into a ``.glb``; the morph targets spool to an unnamed file beside it."""

    def __init__(self, path, info: SequenceInfo, *, overwrite: bool = False) -> None:
        super().__init__(path, info, overwrite=overwrite)
        self._glb = GlbWriter(path, info.faces, base=info.base, fps=info.fps, units=info.units,
                              landmark_indices=info.landmark_indices, frames=info.frames,
                              num_vertices=info.num_vertices, uv=info.uv)

    def _add(self, chunk) -> None:
        for i in range(0, chunk.num_frames, _SLICE):
            self._glb.add(chunk.vertices[i:i + _SLICE], chunk.labels[i:i + _SLICE])

    def _commit(self) -> None:
        self._glb.close()

    def _abort(self) -> None:
        self._glb.abort()  # idempotent
