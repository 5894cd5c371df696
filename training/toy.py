"""Toy meshes and data sets for tests and CI-sized runs (the one fixture module; millimetres throughout).

* :func:`half_sphere`: an icosphere cut in half (a mesh with an open boundary).
* :func:`toy_data`: a tiny 4D face set on a deformed icosphere -- subjects differ by smooth random identity
  modes; each label is a fixed mix of smooth, localised expression fields plus a non-linear "jaw" rotation
  of the lower half, scaled by the subject's size, played neutral -> apex -> neutral.
* :func:`linear_toy_data`: a half sphere whose dense displacements are a fixed linear (smooth) function of a
  few coefficients per frame, observed at 68 landmark vertices.
* :func:`base_face` / :func:`synthetic_transitions`: a face-like 68-landmark configuration and smooth
  landmark transitions between labels on it (a Motion3DGAN training set stand-in).
"""

from __future__ import annotations

import numpy as np
import trimesh
from facemotion_runtime.normalise import normalise
from facemotion_runtime.srvf import srvf, to_unit

from training.data.dataset import FaceData, Take
from training.data.transitions import Transitions


def half_sphere(subdivisions: int = 4, radius: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    """An icosphere (``radius`` mm) cut at z = 0: vertices (N, 3) float64 and faces (F, 3) int64, an open boundary."""
    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    keep = s.vertices[:, 2] >= -1e-9
    fk = s.faces[keep[s.faces].all(1)]
    used = np.unique(fk)
    remap = np.full(len(s.vertices), -1)
    remap[used] = np.arange(len(used))
    return np.asarray(s.vertices[used], np.float64), remap[fk].astype(np.int64)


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


def linear_toy_data(subjects: int = 4, takes: int = 3, frames: int = 20, basis: int = 4, seed: int = 0) -> FaceData:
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


def base_face(seed: int = 0) -> np.ndarray:
    """A fixed face-like 68-landmark configuration (mm): jaw arc, brows, nose, eyes, mouth ring."""
    t = np.linspace(-1.2, 1.2, 17)
    jaw = np.stack([60 * np.sin(t), -70 * np.cos(t) + 10, 20 * np.cos(t)], 1)
    brows = np.stack([np.r_[np.linspace(-45, -10, 5), np.linspace(10, 45, 5)], np.full(10, 40.0), np.full(10, 30.0)], 1)
    nose = np.stack([np.r_[np.zeros(4), np.linspace(-12, 12, 5)], np.r_[np.linspace(30, 0, 4), np.full(5, -5.0)],
                     np.r_[np.linspace(40, 55, 4), np.full(5, 42.0)]], 1)
    a = np.linspace(0, 2 * np.pi, 7)[:-1]
    eyes = np.concatenate([np.stack([c + 12 * np.cos(a), 25 + 5 * np.sin(a), np.full(6, 32.0)], 1) for c in (-30, 30)])
    b = np.linspace(0, 2 * np.pi, 13)[:-1]
    outer = np.stack([25 * np.cos(b), -30 + 10 * np.sin(b), np.full(12, 40.0)], 1)
    c = np.linspace(0, 2 * np.pi, 9)[:-1]
    inner_ring = np.stack([15 * np.cos(c), -30 + 4 * np.sin(c), np.full(8, 38.0)], 1)
    face = np.concatenate([jaw, brows, nose, eyes, outer, inner_ring])
    assert face.shape == (68, 3)
    return face + np.random.default_rng(seed).normal(scale=0.01, size=face.shape)


def synthetic_transitions(num_labels: int = 5, subjects: int = 4, per_pair: int = 3, seed: int = 0,
                          frames: int = 30) -> Transitions:
    """Smooth random landmark motions between per-label target configurations (a stand-in for tests).

    Each label has a smooth displacement field of the face (label 0 = neutral = none); each subject has
    its own neutral (a perturbed :func:`base_face`) and intensity per label; each motion eases from the
    start label's apex to the end label's apex with a random timing and a small smooth wobble.
    """
    rng = np.random.default_rng(seed)
    face = base_face()
    labels = ["neutral"] + [f"label{i}" for i in range(1, num_labels)]
    fields = rng.normal(scale=4.0, size=(num_labels, 68, 3)) + rng.normal(scale=6.0, size=(num_labels, 1, 3))
    fields[:, :, :] *= (np.abs(face[None, :, 1:2] + 30) < 45)  # mostly mouth/lower face
    fields[0] = 0.0
    neutrals = face[None] + rng.normal(scale=2.0, size=(subjects, 68, 3))
    tracks, starts, ends, subj = [], [], [], []
    tt = np.linspace(0.0, 1.0, frames)[:, None, None]
    for s in range(subjects):
        inten = rng.uniform(0.7, 1.3, size=num_labels)
        for a in range(num_labels):
            for b in range(num_labels):
                if a == b:
                    continue
                for _ in range(per_pair):
                    k = rng.uniform(0.6, 1.6)
                    w = tt**k
                    w = w * w * (3 - 2 * w)
                    wobble = np.sin(np.pi * tt) * rng.normal(scale=0.8, size=(1, 68, 3))
                    tr = neutrals[s] + (1 - w) * inten[a] * fields[a] + w * inten[b] * fields[b] + wobble
                    tracks.append(tr)
                    starts.append(a)
                    ends.append(b)
                    subj.append(f"s{s}")
    tracks = np.stack(tracks)
    sidx = np.array([int(x[1:]) for x in subj])
    n = normalise(neutrals[sidx])
    local = (tracks - n.centre[:, None]) / n.scale[:, None]
    unit, amp = to_unit(srvf(local))
    ns = normalise(neutrals)
    protos = fields / float(np.mean(ns.scale))
    names = [f"s{s}" for s in range(subjects)]
    centres, scales = np.asarray(ns.centre).reshape(subjects, 1, 3), np.asarray(ns.scale).reshape(subjects)
    return Transitions(labels, np.array(starts), np.array(ends), local, unit, amp, np.array(subj),
                       np.full(len(starts), "real"), protos, dict(zip(names, ns.shape)),
                       dict(zip(names, centres)), {s: float(x) for s, x in zip(names, scales)}, source="synthetic")
