"""A toy S2D data set for the S2D-Dec tests: a ~1.3k-vertex half sphere whose dense displacements are a
fixed linear (smooth) function of a few coefficients per frame, observed at 68 landmark vertices."""

from __future__ import annotations

import numpy as np
import trimesh

from training.data.dataset import FaceData, Take


def half_sphere(subdivisions: int = 4, radius: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    keep = s.vertices[:, 2] >= -1e-9
    fk = s.faces[keep[s.faces].all(1)]
    used = np.unique(fk)
    remap = np.full(len(s.vertices), -1)
    remap[used] = np.arange(len(used))
    return np.asarray(s.vertices[used], np.float64), remap[fk].astype(np.int64)


def toy_data(subjects: int = 4, takes: int = 3, frames: int = 20, basis: int = 4, seed: int = 0) -> FaceData:
    """FaceData in mm: per frame, displacement = sum_k c_k * B_k (smooth Gaussian bumps, ~5 mm)."""
    rng = np.random.default_rng(seed)
    v, f = half_sphere()
    lm = np.sort(rng.choice(len(v), 68, replace=False))
    centres = v[rng.choice(len(v), basis, replace=False)]
    dirs = rng.normal(size=(basis, 3))
    bumps = np.exp(-((v[None] - centres[:, None]) ** 2).sum(-1) / (2 * 30.0 ** 2))  # (K, N)
    fields = 5.0 * bumps[..., None] * dirs[:, None, :]  # (K, N, 3)
    neutrals, all_takes = {}, []
    for s in range(subjects):
        name = f"s{s}"
        neutrals[name] = (v * (1 + 0.05 * s)).astype(np.float32)
        for t in range(takes):
            c = np.sin(np.linspace(0, np.pi, frames))[:, None] * rng.normal(size=(1, basis))
            disp = np.einsum("tk,knd->tnd", c, fields)
            all_takes.append(Take(name, f"label{t}", (neutrals[name][None] + disp).astype(np.float32)))
    return FaceData(f, lm.astype(np.int64), neutrals, all_takes, "mm", "toy:half-sphere")
