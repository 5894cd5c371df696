"""A 4D face sequence and its files.

:class:`Sequence` holds ``vertices`` (T, N, 3) float32 in ``units`` (facemotion works in millimetres),
``faces`` (F, 3) int32, the landmark vertex indices (68,), one expression label per frame, and ``fps``.
Landmark tracks are ``vertices[:, landmark_indices]``. It saves through the output layer
(:mod:`facemotion_runtime.writers`) as one ``.npz``, a folder of per-frame OBJ/PLY meshes
(``frame_00000.obj`` ...), a binary glTF ``.glb`` or a preview (``.gif``/``.png``); every write is
atomic (temporary file or folder, then rename).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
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

    def __post_init__(self) -> None:
        self.vertices = np.asarray(check_vertices(self.vertices, "sequence"), dtype=np.float32)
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
                           float(z["fps"]), str(z["units"]))
        except FileNotFoundError:
            raise FaceMotionError(f"sequence file {path} does not exist") from None
        except (OSError, KeyError, ValueError) as exc:
            raise FaceMotionError(f"{path} is not a facemotion .npz sequence ({exc})") from None
