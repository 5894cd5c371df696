"""An ARKit ``.glb``: the face's 52 ARKit shapes as morph targets, played by a weights animation.

The mesh is the face's base (its neutral); morph target ``i`` is the delta of ``ARKIT_NAMES[i]`` (given
by the caller, ``(52, N, 3)`` in the face's units), named in ``mesh.extras.targetNames``, so engines and
tools that know ARKit names (three.js, Blender, Unity, Unreal) can drive or re-use the targets. The
animation keys the ``(T, 52)`` weights at ``t = i / fps`` and holds the last frame one frame period.
Size: about ``52 x N x 12`` bytes of targets plus ``(T + 1) x 52 x 4`` of weights (half the targets with
``quantize=True``, ``KHR_mesh_quantization``); see :mod:`facemotion_runtime.morph_glb` for the layout.

:class:`ArkitGlbWriter` streams weight chunks (they are small: 208 bytes a frame) and writes the file
atomically on :meth:`~ArkitGlbWriter.close`; :func:`write_arkit_glb` writes a whole ``(T, 52)`` array.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ._atomic import ClosingWriter
from .arkit_files import _chunk_weights
from .arkit_names import ARKIT_NAMES
from .errors import InputError, OutputError
from .gltf import NORMAL_MODES, UNIT_TO_METRES, vertex_normals
from .morph_glb import write_morph_glb


class ArkitGlbWriter(ClosingWriter):
    """Stream ``(t, 52)`` ARKit weight chunks into a ``.glb`` whose morph targets are the 52 shapes.

    ``base`` (N, 3) the neutral face and ``deltas`` (52, N, 3) its ARKit shapes in ``units``; ``faces``
    (F, 3) triangles. ``normals``: ``"base"`` (rest normals) or None. Use as a context manager: an
    exception discards everything and no file is written.
    """

    def __init__(self, path: str | os.PathLike, faces: np.ndarray, *, base: np.ndarray, deltas: np.ndarray,
                 fps: float = 30.0, units: str = "mm", normals: str | None = "base", quantize: bool = False,
                 landmark_indices: np.ndarray | None = None, name: str = "face",
                 uv: np.ndarray | None = None) -> None:
        if units not in UNIT_TO_METRES:
            raise InputError(f"unknown units '{units}'; use one of {sorted(UNIT_TO_METRES)}")
        if normals not in NORMAL_MODES or normals == "animated":
            raise InputError(f"normals must be 'base' or None for an ARKit .glb, got {normals!r}")
        if not fps > 0:
            raise InputError(f"fps must be > 0, got {fps}")
        scale = UNIT_TO_METRES[units]
        b = np.asarray(base, dtype=np.float64)
        d = np.asarray(deltas, dtype=np.float64)
        if b.ndim != 2 or b.shape[1] != 3:
            raise InputError(f"base must be (N, 3), got {b.shape}")
        if d.shape != (len(ARKIT_NAMES),) + b.shape:
            raise InputError(f"deltas must be ({len(ARKIT_NAMES)}, {len(b)}, 3) ARKit shapes, got {d.shape}")
        if not (np.all(np.isfinite(b)) and np.all(np.isfinite(d))):
            raise InputError("base or deltas hold NaN or inf; fix the face before writing")
        self.path, self.fps, self.units, self.quantize, self.name = Path(path), float(fps), units, quantize, name
        self.faces = np.asarray(faces, dtype=np.int64)
        self.base, self.deltas = b * scale, (d * scale).astype(np.float32)
        self.normals = None if normals is None else vertex_normals(self.base, self.faces)
        self.landmark_indices = None if landmark_indices is None else np.asarray(landmark_indices).tolist()
        self.uv = uv  # per-vertex texture coordinates (N, 2), written as TEXCOORD_0
        self._chunks: list[np.ndarray] = []
        self.labels: list[str] = []
        self._closed = False

    def add(self, chunk, labels: list[str] | None = None) -> None:
        """Append ``(t, 52)`` weights, or a Sequence chunk with ``.blendshapes`` (and ``.labels``)."""
        if self._closed:
            raise OutputError("this ArkitGlbWriter is closed; create a new one")
        w = _chunk_weights(chunk)
        labels = getattr(chunk, "labels", None) if labels is None else labels
        labels = [""] * len(w) if labels is None else [str(s) for s in labels]
        if len(labels) != len(w):
            raise InputError(f"{len(w)} frames but {len(labels)} labels")
        self._chunks.append(w)
        self.labels.extend(labels)

    def abort(self) -> None:
        """Drop everything; no file is written."""
        self._closed = True
        self._chunks = []

    def close(self) -> Path:
        """Write the ``.glb`` (atomically) and return its path."""
        if self._closed:
            raise OutputError("this ArkitGlbWriter is already closed")
        if not self._chunks:
            self.abort()
            raise InputError("no frames were added; a glTF animation needs at least one frame")
        weights = np.concatenate(self._chunks, 0)
        self._closed = True
        self._chunks = []
        return write_morph_glb(
            self.path, base=self.base, faces=self.faces, targets=self.deltas, weights=weights, fps=self.fps,
            target_names=list(ARKIT_NAMES), normals=self.normals, quantize=self.quantize, name=self.name, uv=self.uv,
            asset_extras={"units": "metres", "source_units": self.units,
                          "note": f"coordinates converted from {self.units} to metres"},
            scene_extras={"fps": self.fps, "num_frames": len(weights), "labels": self.labels,
                          "layout": "arkit52"},
            mesh_extras={} if self.landmark_indices is None else {"landmark_indices": self.landmark_indices},
            animation_name="arkit")


def write_arkit_glb(path: str | os.PathLike, weights, *, faces: np.ndarray, base: np.ndarray,
                    deltas: np.ndarray, fps: float = 30.0, units: str = "mm", labels: list[str] | None = None,
                    **kwargs) -> Path:
    """Write ``(T, 52)`` weights over the face ``base``/``deltas``/``faces`` as an ARKit ``.glb``."""
    with ArkitGlbWriter(path, faces, base=base, deltas=deltas, fps=fps, units=units, **kwargs) as w:
        w.add(weights, labels)
    return Path(path)
