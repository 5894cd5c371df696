"""A 4D face sequence and its files.

:class:`Sequence` holds ``vertices`` (T, N, 3) float32 in ``units`` (facemotion works in millimetres),
``faces`` (F, 3) int32, the landmark vertex indices (68,), one expression label per frame, and ``fps``.
Landmark tracks are ``vertices[:, landmark_indices]``. It saves through the output layer
(:mod:`facemotion_runtime.writers`) as one ``.npz``, a folder of per-frame OBJ/PLY meshes
(``frame_00000.obj`` ...; with ``uv``, texture coordinates go into every format that holds them), a binary glTF ``.glb`` or a preview (``.gif``/``.png``); every write is
atomic (temporary file or folder, then rename).
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import InitVar, dataclass, field
from pathlib import Path

import numpy as np

from .errors import FaceMotionError, InputError
from .limits import check_fps
from .mesh_io import check_vertices, faces_hash


@dataclass
class Sequence:
    """An animated face mesh of fixed topology."""

    vertices: np.ndarray
    faces: np.ndarray
    landmark_indices: np.ndarray
    labels: list[str] = field(default_factory=list)
    fps: float = 30.0
    units: str = "mm"
    #: ARKit blendshape weights (T, 52) float32 in [0, 1], columns in :data:`~.arkit_names.ARKIT_NAMES`
    #: order (None when the models have no ARKit rig)
    blendshapes: np.ndarray | None = None
    #: texture coordinates (N, 2) of the mesh, when it had them (a fitted face keeps its file's UVs)
    uv: np.ndarray | None = None
    #: the vertices were already checked finite and within the coordinate bound where they were computed (the
    #: runtime's decoders, :func:`~.mesh_io.check_decoded`; chunks of checked sequences): their scan is skipped
    checked: InitVar[bool] = False

    def __post_init__(self, checked: bool = False) -> None:
        self.vertices = np.asarray(self.vertices if checked else check_vertices(self.vertices, "sequence"),
                                   dtype=np.float32)
        if self.vertices.ndim != 3:
            raise InputError(f"sequence vertices must be (T, N, 3), got {self.vertices.shape}")
        self.faces = np.asarray(self.faces, dtype=np.int32)
        self.landmark_indices = np.asarray(self.landmark_indices, dtype=np.int64)
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise InputError(f"sequence faces must be (F, 3) triangles, got {self.faces.shape}")
        if self.faces.max() >= self.num_vertices or self.landmark_indices.max(initial=-1) >= self.num_vertices:
            raise InputError("sequence faces or landmark indices point past its vertices")
        if not self.labels:
            self.labels = [""] * self.num_frames
        if len(self.labels) != self.num_frames:
            raise InputError(f"sequence has {self.num_frames} frames but {len(self.labels)} labels")
        self.fps = check_fps(self.fps)
        if self.blendshapes is not None:
            w = np.asarray(self.blendshapes, dtype=np.float32)
            if w.shape != (self.num_frames, 52) or not np.all((w >= 0) & (w <= 1)):
                raise InputError(f"blendshapes must be ({self.num_frames}, 52) weights in [0, 1], got shape "
                                 f"{w.shape}" + ("" if w.shape != (self.num_frames, 52) else " with values outside"))
            self.blendshapes = w
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float32)
            if self.uv.shape != (self.num_vertices, 2) or not np.all(np.isfinite(self.uv)):
                raise InputError(f"uv must be ({self.num_vertices}, 2) finite texture coordinates, got {self.uv.shape}")

    @property
    def blendshape_names(self) -> tuple[str, ...]:
        """The names of the :attr:`blendshapes` columns (Apple's 52 ARKit names, in Apple's order)."""
        from .arkit_names import ARKIT_NAMES

        return ARKIT_NAMES

    @property
    def num_frames(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[1])

    @property
    def landmarks(self) -> np.ndarray:
        """Landmark tracks (T, k, 3)."""
        return self.vertices[:, self.landmark_indices]

    @property
    def topology_hash(self) -> str:
        return faces_hash(self.faces, self.num_vertices)

    def save(self, path: str | os.PathLike, format: str | None = None, *, overwrite: bool = False) -> Path:
        """Save as ``.npz``, ``.glb``, a folder of per-frame meshes (``format`` 'obj' or 'ply'), or a preview.

        The format comes from ``format`` or else from the suffix; a path without a suffix is a folder of
        OBJ frames (see :mod:`facemotion_runtime.writers`). An existing non-empty folder that is not a
        previous frame output is replaced only with ``overwrite=True``.
        """
        from .writers import SequenceInfo, write_chunks

        return write_chunks([self], [(path, format)], info=SequenceInfo.of(self), overwrite=overwrite)[0]

    @classmethod
    def load(cls, path: str | os.PathLike) -> Sequence:
        """Load a sequence written by :meth:`save` as ``.npz``."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                return cls(z["vertices"], z["faces"], z["landmark_indices"], [str(s) for s in z["labels"]],
                           float(z["fps"]), str(z["units"]), uv=z["uv"] if "uv" in z else None)
        except FileNotFoundError:
            raise FaceMotionError(f"sequence file {path} does not exist") from None
        except (OSError, KeyError, ValueError) as exc:
            raise FaceMotionError(f"{path} is not a facemotion .npz sequence ({exc})") from None


def collect(chunks: Iterable[Sequence], total: int) -> Sequence:
    """One :class:`Sequence` of ``total`` frames from consecutive chunks, filled in place (one copy; none
    when the first chunk holds them all)."""
    out, weights, labels, t, first = None, None, [], 0, None
    for c in chunks:
        if first is None and c.num_frames == total:  # one chunk is the whole sequence: no copy, no re-check
            first, t = c, total
            continue
        if out is None:
            if first is not None:
                raise InputError(f"internal error: more than the {total} frames expected")
            first, out = c, np.empty((total, c.num_vertices, 3), dtype=np.float32)
            if c.blendshapes is not None:
                weights = np.empty((total, c.blendshapes.shape[1]), dtype=np.float32)
        out[t:t + c.num_frames] = c.vertices
        if weights is not None:
            weights[t:t + c.num_frames] = c.blendshapes
        labels += c.labels
        t += c.num_frames
    if first is None or t != total:
        raise InputError(f"internal error: {t} frames produced, {total} expected")
    if out is None:
        return first
    return Sequence(out, first.faces, first.landmark_indices, labels, first.fps, first.units, blendshapes=weights,
                    uv=first.uv, checked=True)  # every chunk was checked when it was made


def concat(chunks: list[Sequence]) -> Sequence:
    """Join consecutive chunks of one sequence."""
    first = chunks[0]
    weights = ([c.blendshapes for c in chunks] if all(c.blendshapes is not None for c in chunks) else None)
    return Sequence(np.concatenate([c.vertices for c in chunks]), first.faces, first.landmark_indices,
                    [lab for c in chunks for lab in c.labels], first.fps, first.units,
                    blendshapes=None if weights is None else np.concatenate(weights), uv=first.uv, checked=True)
