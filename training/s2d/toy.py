"""A tiny synthetic 4D face set (a deformed icosphere) for tests and CI-sized runs of S2D code.

Radius ~80 mm; 68 landmarks spread over the front; subjects differ by smooth random identity modes;
each label is a fixed mix of smooth, localised expression fields plus a non-linear "jaw" rotation of
the lower half, scaled by the subject's size, played neutral -> apex -> neutral. Millimetres.
"""

from __future__ import annotations

import numpy as np
import trimesh

from training.data.dataset import FaceData, Take


def _fields(v: np.ndarray, rng: np.random.Generator, n: int, width: float) -> np.ndarray:
    """``n`` smooth localised displacement fields (n, N, 3) of unit peak on vertices ``v``."""
    centres = v[rng.integers(0, len(v), n)]
    dirs = rng.normal(size=(n, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    d2 = ((v[None] - centres[:, None]) ** 2).sum(-1)
    return np.exp(-d2 / (2 * width ** 2))[..., None] * dirs[:, None]


def toy_data(subjects: int = 6, labels: int = 6, frames: int = 12, subdivisions: int = 3,
             seed: int = 0) -> FaceData:
    """``subjects`` x ``labels`` expression takes of ``frames`` frames on an icosphere."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=80.0)
    base = np.asarray(mesh.vertices, np.float64)
    faces = np.asarray(mesh.faces, np.int64)
    front = np.flatnonzero(base[:, 2] > 20.0)
    landmarks = np.sort(rng.choice(front, 68, replace=len(front) < 68))
    ident = 6.0 * _fields(base, rng, 8, 35.0)
    expr = 8.0 * _fields(base, rng, 10, 18.0)
    names = [f"label{i}" for i in range(labels)]
    mix = rng.uniform(0, 1, (labels, len(expr))) * (rng.uniform(size=(labels, len(expr))) < 0.4)
    jaw = rng.uniform(0.05, 0.25, labels)
    neutrals, takes = {}, []
    t = np.sin(np.linspace(0, np.pi, frames)) ** 2
    for s in range(subjects):
        name = f"subject{s:02d}"
        neutral = base + np.tensordot(rng.normal(size=len(ident)), ident, axes=(0, 0))
        size = float(np.linalg.norm(neutral - neutral.mean(0), axis=1).mean() / 80.0)
        neutrals[name] = neutral.astype(np.float32)
        for li, lab in enumerate(names):
            lin = np.tensordot(mix[li], expr, axes=(0, 0)) * size  # (N, 3)
            ang = jaw[li] * t  # (T,)
            low = np.clip(-neutral[:, 1] / 80.0, 0, None)  # weight of the lower half
            y, z = neutral[:, 1], neutral[:, 2]
            c, sn = np.cos(ang[:, None] * low[None]), np.sin(ang[:, None] * low[None])
            rot = np.zeros((frames,) + neutral.shape)
            rot[..., 1] = c * y - sn * z - y
            rot[..., 2] = sn * y + c * z - z
            verts = neutral[None] + t[:, None, None] * lin[None] + rot
            takes.append(Take(name, lab, verts.astype(np.float32), apex=frames // 2))
    return FaceData(faces, landmarks.astype(np.int64), neutrals, takes, "mm", f"toy:{seed}")
