"""A user's mesh fitted to the bundled face: the container, its ``.fit.npz`` file, and the frame mapping.

A :class:`FittedFace` holds the user's mesh (vertices in mm, faces, UVs when the file had them), the
*fitted template* (the bundled face registered onto it: the face the models animate) and the
correspondence: each user vertex is a barycentric blend of three template vertices plus a fixed offset,

    user(t) = w0 * template(t)[c0] + w1 * template(t)[c1] + w2 * template(t)[c2] + offset,

all in the template's frame (the models animate in it), then rotated and moved back into the user's
frame (``rotation``, ``translation``). Animating a fitted face is animating the template plus one
gather-and-blend per frame (:meth:`FittedFace.map`). This module is numpy only: fitting needs the ``[fit]`` extra, animating does not.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from .errors import FaceMotionError, TopologyError
from .mesh_io import Mesh, faces_hash

FORMAT = "facemotion-fit"
FORMAT_VERSION = 1
SUFFIX = ".fit.npz"


@dataclass
class FittedFace:
    """A user mesh and its correspondence to the (registered) bundled face; everything in mm."""

    vertices: np.ndarray  # (M, 3) the user's neutral mesh
    faces: np.ndarray  # (F, 3) the user's triangles
    template: np.ndarray  # (N, 3) the bundled face registered onto the user's mesh, in the template frame
    template_hash: str  # topology hash of the bundled face it was fitted with
    corners: np.ndarray  # (M, 3) template vertex indices per user vertex
    weights: np.ndarray  # (M, 3) barycentric weights
    offsets: np.ndarray  # (M, 3) user vertex - blend of the fitted template (template frame)
    landmark_indices: np.ndarray  # (68,) user vertices nearest the template's landmarks
    uv: np.ndarray | None = None  # (M, 2) texture coordinates, when the mesh file had them
    report: dict = field(default_factory=dict)  # how the fit went (alignment, residuals, repairs)
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))  # template frame -> user frame
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        self.faces = np.asarray(self.faces, dtype=np.int64)
        self.template = np.asarray(self.template, dtype=np.float64)
        self.corners = np.asarray(self.corners, dtype=np.int64)
        self.weights = np.asarray(self.weights, dtype=np.float64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64)
        self.landmark_indices = np.asarray(self.landmark_indices, dtype=np.int64)
        m = len(self.vertices)
        if self.corners.shape != (m, 3) or self.weights.shape != (m, 3) or self.offsets.shape != (m, 3):
            raise FaceMotionError(f"fitted face: correspondence arrays must be ({m}, 3), got corners "
                                  f"{self.corners.shape}, weights {self.weights.shape}, offsets {self.offsets.shape}")
        if self.corners.min(initial=0) < 0 or self.corners.max(initial=0) >= len(self.template):
            raise FaceMotionError("fitted face: correspondence points outside the template; refit the mesh")
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float64)
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        self.translation = np.asarray(self.translation, dtype=np.float64).reshape(3)

    @property
    def num_vertices(self) -> int:
        return len(self.vertices)

    @property
    def mesh(self) -> Mesh:
        """The user's neutral mesh (mm)."""
        return Mesh(self.vertices, self.faces)

    def template_mesh(self, faces: np.ndarray) -> FittedTemplate:
        """The fitted template with the bundled face's ``faces``: the neutral the pipeline animates."""
        if faces_hash(faces, len(self.template)) != self.template_hash:
            raise TopologyError(
                f"this fitted face was made with another bundled face (topology {self.template_hash}); "
                "fit the mesh again with these models (facemotion fit --mesh ... --out ...)")
        return FittedTemplate(self.template, np.asarray(faces), fitted=self)

    def map(self, template_frames: np.ndarray) -> np.ndarray:
        """Template frames (T, N, 3) or (N, 3) -> the user's vertices (T, M, 3) or (M, 3): one gather-and-blend.

        The rotation back to the user's frame is applied to whichever side is smaller (the template
        frames or the result); the gathers are flat row takes, the fastest numpy form measured.
        """
        f = np.asarray(template_frames)
        single = f.ndim == 2
        f = f[None] if single else f
        t, n = f.shape[0], f.shape[1]
        rot = None if np.array_equal(self.rotation, np.eye(3)) else self.rotation.astype(f.dtype, copy=False)
        rotate_first = rot is not None and n <= self.num_vertices
        if rotate_first:
            f = np.einsum("tnk,jk->tnj", f, rot)
        flat, base = f.reshape(t * n, 3), (np.arange(t) * n)[:, None]
        w = self.weights.astype(f.dtype, copy=False)
        out = np.take(flat, (base + self.corners[:, 0]).ravel(), axis=0).reshape(t, -1, 3)
        out *= w[:, 0:1]
        for k in (1, 2):
            g = np.take(flat, (base + self.corners[:, k]).ravel(), axis=0).reshape(t, -1, 3)
            g *= w[:, k:k + 1]
            out += g
        if rot is None:
            out += self.offsets.astype(f.dtype, copy=False)
        elif rotate_first:
            out += (self.offsets @ self.rotation.T).astype(f.dtype, copy=False)
        else:
            out += self.offsets.astype(f.dtype, copy=False)
            out = np.einsum("tmk,jk->tmj", out, rot)
        out += self.translation.astype(f.dtype, copy=False)
        return out[0] if single else out

    def map_shapes(self, deltas: np.ndarray) -> np.ndarray:
        """Template shape deltas (K, N, 3) (e.g. the bundle's 52 ARKit shapes) -> the user's (K, M, 3).

        Deltas are vectors: the same barycentric blend as :meth:`map`, rotated into the user's frame,
        without the offsets and the translation.
        """
        d = np.asarray(deltas)
        out = np.zeros((len(d), self.num_vertices, 3), dtype=np.result_type(d.dtype, np.float32))
        for k in range(3):  # three gathers over all shapes at once
            out += d[:, self.corners[:, k]] * self.weights[:, k, None].astype(out.dtype)
        return out if np.array_equal(self.rotation, np.eye(3)) else out @ self.rotation.T.astype(out.dtype)

    # ------------------------------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write a ``.fit.npz`` atomically."""
        path = Path(path)
        arrays = dict(format=np.asarray(FORMAT), format_version=np.int64(FORMAT_VERSION),
                      vertices=self.vertices, faces=self.faces.astype(np.int32),
                      template=self.template, template_hash=np.asarray(self.template_hash),
                      corners=self.corners.astype(np.int32), weights=self.weights.astype(np.float32),
                      offsets=self.offsets.astype(np.float32),
                      landmark_indices=self.landmark_indices, report=np.asarray(json.dumps(self.report)),
                      rotation=self.rotation, translation=self.translation)
        if self.uv is not None:
            arrays["uv"] = self.uv
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> FittedFace:
        """Read a ``.fit.npz`` written by :meth:`save`."""
        path = Path(path)
        if not path.is_file():
            raise FaceMotionError(f"fitted face {path} does not exist; make one with facemotion fit --mesh M --out {path}")
        try:
            with np.load(path, allow_pickle=False) as z:
                if "format" not in z or str(z["format"]) != FORMAT:
                    raise FaceMotionError(f"{path} is not a fitted face (.fit.npz from facemotion fit)")
                if int(z["format_version"]) > FORMAT_VERSION:
                    raise FaceMotionError(f"{path} is fitted-face format {int(z['format_version'])}; this "
                                          f"facemotion reads up to {FORMAT_VERSION}: upgrade facemotion")
                return cls(z["vertices"], z["faces"], z["template"], str(z["template_hash"]), z["corners"],
                           z["weights"], z["offsets"], z["landmark_indices"],
                           z["uv"] if "uv" in z else None, json.loads(str(z["report"])), z["rotation"],
                           z["translation"])
        except FaceMotionError:
            raise
        except (OSError, KeyError, ValueError) as exc:
            raise FaceMotionError(f"{path} is not a readable fitted face ({exc}); fit the mesh again") from None


def is_fitted_path(mesh) -> bool:
    """Whether ``mesh`` names a fitted-face file (``.npz``) rather than an OBJ/PLY."""
    return isinstance(mesh, (str, os.PathLike)) and str(mesh).lower().endswith(".npz")


@dataclass(frozen=True)
class FittedTemplate(Mesh):
    """The fitted template as a :class:`Mesh` (what the pipeline animates) that knows its :class:`FittedFace`."""

    fitted: FittedFace | None = None


def fitted_neutral(mesh, faces: np.ndarray) -> FittedTemplate:
    """The neutral to animate for a fitted face (a :class:`FittedFace`, its file, or its template already)."""
    if isinstance(mesh, FittedTemplate):
        return mesh
    fitted = mesh if isinstance(mesh, FittedFace) else FittedFace.load(mesh)
    return fitted.template_mesh(faces)


def output_topology(neutral: Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(neutral vertices, faces, landmark indices or None) that outputs are written in: the user's, when fitted."""
    fitted = getattr(neutral, "fitted", None)
    if fitted is None:
        return neutral.vertices, neutral.faces, None
    return fitted.vertices, fitted.faces, fitted.landmark_indices
