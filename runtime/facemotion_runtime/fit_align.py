"""The similarity that brings the template onto a user's mesh: from 68 landmarks, or found automatically.

* :func:`umeyama`: the least-squares similarity (scale, rotation, translation) between point sets;
* :func:`read_landmarks`: 68 vertex indices (Multi-PIE order) or 68 points, from .json/.npy/.txt;
* :func:`auto_align`: no landmarks: a similarity ICP from 48 start rotations (the cube group, alone and
  after a principal-axes alignment; user points onto the template, trimmed, so a cropped or holed mesh
  still aligns), the best refined on the face proper by a point-to-plane ICP; it is *unsure* when its
  fit is loose or a clearly different rotation fits about as well, and the caller says so.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from itertools import permutations, product
from pathlib import Path

import numpy as np

from .errors import InputError

NUM_LANDMARKS = 68
SAMPLE_POINTS = 3000  # user surface points used by the automatic alignment
FACE_RADIUS = 1.3
TEMPLATE_SAMPLES = 20000  # template surface points they are matched to (with the template's vertices)
ICP_ITERATIONS = 20
PLANE_ITERATIONS = 30  # point-to-plane steps of the final refinement on the face proper
COARSE_POINTS, COARSE_ITERATIONS = 800, 12  # every start runs this cheaper ICP first
REFINED = 4  # the best coarse starts run the full ICP
TRIM = 0.8  # fraction of closest pairs kept by each ICP step
#: median gap user -> template after the whole-head ICP, / the template's size, above which an alignment is
#: unsure: measured on re-meshed ICT identities (benchmarks/fit.py), heads at <= 0.5 % met the accuracy goal
#: without landmarks, heads at >= 0.6 % did not (their mouths land a few mm off)
UNSURE_RESIDUAL = 0.0055
UNSURE_GAP = 1.25  # a distinct rotation whose residual is within this factor of the best makes it unsure


@dataclass(frozen=True)
class Similarity:
    """``x -> scale * x @ rotation.T + translation``."""

    scale: float
    rotation: np.ndarray
    translation: np.ndarray

    def apply(self, points: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(points) @ self.rotation.T + self.translation


def umeyama(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> Similarity:
    """The similarity minimising sum w |s R source + t - target|^2 (Umeyama 1991), reflections excluded."""
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mu_s, mu_t = w @ source, w @ target
    a, b = source - mu_s, target - mu_t
    cov = (b * w[:, None]).T @ a
    u, sig, vt = np.linalg.svd(cov)
    d = np.ones(3)
    d[2] = np.sign(np.linalg.det(u) * np.linalg.det(vt)) or 1.0
    rotation = u @ np.diag(d) @ vt
    var = float(w @ (a**2).sum(1))
    scale = float((sig * d).sum() / var) if var > 0 else 1.0
    return Similarity(scale, rotation, mu_t - scale * rotation @ mu_s)


def read_landmarks(path: str | os.PathLike, num_vertices: int) -> np.ndarray:
    """68 landmarks from a file: int indices (68,) into the mesh, or points (68, 3) in the mesh's units."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"landmarks file {path} does not exist; give a .json/.npy/.txt of 68 indices or points")
    try:
        if path.suffix.lower() == ".json":
            data = json.loads(path.read_text())
            if isinstance(data, dict):
                key = next((k for k in ("multi_pie_68", "landmarks", "indices", "points") if k in data), None)
                if key is None:
                    raise InputError(f"{path}: a landmarks JSON object needs a 'landmarks' (or 'indices', "
                                     "'points', 'multi_pie_68') entry")
                data = data[key]
            values = np.asarray(data)
        elif path.suffix.lower() == ".npy":
            values = np.load(path, allow_pickle=False)
        else:
            values = np.loadtxt(path, ndmin=1)
    except (ValueError, OSError, json.JSONDecodeError) as exc:
        raise InputError(f"{path} could not be read as landmarks ({exc}); give 68 indices or 68 x y z rows") from None
    return check_landmarks(values, num_vertices, str(path))


def check_landmarks(values, num_vertices: int, where: str = "landmarks") -> np.ndarray:
    """Validate landmarks: (68,) integer vertex indices in range, or (68, 3) finite points."""
    a = np.asarray(values)
    if a.dtype.kind not in "iuf":
        raise InputError(f"{where}: landmarks must be numbers (68 vertex indices or 68 x y z points)")
    if a.ndim == 2 and a.shape[1] == 1:
        a = a[:, 0]
    if len(a) != NUM_LANDMARKS or a.ndim not in (1, 2) or (a.ndim == 2 and a.shape[1] != 3):
        raise InputError(f"{where}: need {NUM_LANDMARKS} landmarks (Multi-PIE order), as indices (68,) or "
                         f"points (68, 3); got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{where}: landmarks hold NaN or inf values")
    if a.ndim == 2:
        return a.astype(np.float64)
    if not np.all(a == np.round(a)):
        raise InputError(f"{where}: landmark indices must be whole numbers (vertex indices)")
    a = a.astype(np.int64)
    bad = a[(a < 0) | (a >= num_vertices)]
    if len(bad):
        raise InputError(f"{where}: landmark indices {bad[:5].tolist()} are outside the mesh's {num_vertices} "
                         "vertices (0-based); check that they belong to this mesh")
    if len(np.unique(a)) < NUM_LANDMARKS:
        raise InputError(f"{where}: landmark indices repeat; give 68 distinct vertices in Multi-PIE order")
    return a


def _start_rotations() -> list[np.ndarray]:
    """The 24 rotations of the cube group."""
    out = []
    for perm in permutations(range(3)):
        for signs in product((1.0, -1.0), repeat=3):
            r = np.zeros((3, 3))
            r[np.arange(3), perm] = signs
            if np.linalg.det(r) > 0:
                out.append(r)
    return out


@dataclass(frozen=True)
class AutoAlignment:
    """The chosen similarity (template -> user), its relative residual, and whether it is unsure."""

    similarity: Similarity
    residual: float  # median distance user point -> template, / template size
    runner_up: float  # the best residual among clearly different rotations
    unsure: bool
    inliers: float  # fraction of user points within 2 % of the template size


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0,
                    normals: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """``count`` points spread uniformly by area over a triangle mesh (so sampling does not follow meshing);
    with ``normals``, also their triangles' unit normals."""
    rng = np.random.default_rng(seed)
    tri = vertices[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    pick = rng.choice(len(faces), count, p=area / area.sum())
    r = rng.random((count, 2))
    flip = r.sum(1) > 1
    r[flip] = 1 - r[flip]
    t = tri[pick]
    points = t[:, 0] + r[:, :1] * (t[:, 1] - t[:, 0]) + r[:, 1:] * (t[:, 2] - t[:, 0])
    return (points, cross[pick] / np.maximum(area[pick], 1e-300)[:, None]) if normals else points


def face_region(template: np.ndarray, faces: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """The template triangles of the face proper: within :data:`FACE_RADIUS` x the landmarks' radius of their centre."""
    centre, radius = _region_ball(template, landmarks)
    return faces[np.linalg.norm(template[faces].mean(1) - centre, axis=1) < radius]


def _icp(pts, points, tree, s, rot, t, iterations, allowed=None):
    """Trimmed similarity ICP of ``pts`` onto ``points`` (KD-tree ``tree``); ``allowed`` masks usable targets."""
    for _ in range(iterations):
        d, idx = tree.query(s * pts @ rot.T + t)
        ok = np.ones(len(d), bool) if allowed is None else allowed[idx]
        keep = ok & (d <= np.quantile(d[ok], TRIM)) if ok.any() else d <= np.quantile(d, TRIM)
        sim = umeyama(pts[keep], points[idx[keep]])
        s, rot, t = sim.scale, sim.rotation, sim.translation
    return s, rot, t


def _rotation_vector(w: np.ndarray) -> np.ndarray:
    """The rotation matrix of the rotation vector ``w`` (Rodrigues)."""
    th = float(np.linalg.norm(w))
    if th == 0:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def _icp_plane(pts, points, normals, tree, s, rot, t, iterations, allowed):
    """Trimmed point-to-plane similarity ICP of ``pts`` onto the surface ``points`` / ``normals`` (only
    the ``allowed`` targets): each step solves the linearised rotation, scale and translation (7 unknowns)
    that move every point along its target's normal onto the tangent plane. It slides along the surface
    where point-to-point ICP crawls, so it settles the face's features (nose, brows, chin) in a few steps."""
    for _ in range(iterations):
        y = s * pts @ rot.T + t
        d, idx = tree.query(y)
        ok = allowed[idx]
        if not ok.any():
            break
        keep = ok & (d <= np.quantile(d[ok], TRIM))
        p, q, n = y[keep], points[idx[keep]], normals[idx[keep]]
        centre = p.mean(0)
        pc = p - centre
        a = np.concatenate([np.cross(pc, n), (pc * n).sum(1, keepdims=True), n], axis=1)
        x = np.linalg.lstsq(a, ((q - p) * n).sum(1), rcond=None)[0]
        step, grow = _rotation_vector(x[:3]), 1.0 + x[3]
        s, rot, t = grow * s, step @ rot, grow * step @ (t - centre) + centre + x[4:]
    return s, rot, t


def auto_align(template: np.ndarray, template_faces: np.ndarray, user: np.ndarray, user_faces: np.ndarray,
               landmarks: np.ndarray | None = None, seed: int = 0) -> AutoAlignment:
    """Find the similarity template -> user without landmarks (see the module docstring).

    Surface samples of both (so sampling does not follow meshing); each start rotation runs a trimmed
    ICP onto the whole template; with the template's ``landmarks``, the best is then refined on the face
    proper (:func:`face_region`; point-to-plane, :func:`_icp_plane`), since heads differ most at the neck
    and the back.
    """
    from scipy.spatial import cKDTree

    from .fit_register import vertex_normals

    pts = surface_samples(user, user_faces, SAMPLE_POINTS, seed)
    samples, sample_normals = surface_samples(template, template_faces, TEMPLATE_SAMPLES, seed, normals=True)
    points = np.concatenate([template, samples])
    normals = np.concatenate([vertex_normals(template, template_faces), sample_normals])
    size = float(np.linalg.norm(template.max(0) - template.min(0)))
    tree = cKDTree(points)
    t_mu, u_mu = points.mean(0), pts.mean(0)
    scale0 = np.sqrt(((points - t_mu) ** 2).sum(1).mean() / ((pts - u_mu) ** 2).sum(1).mean())
    # starts: the 24 cube rotations, and the same composed with the principal-axes alignment
    _, _, ut = np.linalg.svd(pts - u_mu, full_matrices=False)
    _, _, tt = np.linalg.svd(points - t_mu, full_matrices=False)
    pca = tt.T @ ut
    pca = pca if np.linalg.det(pca) > 0 else tt.T @ np.diag([1.0, 1.0, -1.0]) @ ut
    starts = _start_rotations()
    starts += [tt.T @ c @ tt @ pca for c in starts]
    coarse = pts[:COARSE_POINTS]  # the samples are in random order
    results = []
    for r0 in starts:  # user -> template: y = s R p + t; coarse, then the best few in full
        s, rot, t = _icp(coarse, points, tree, scale0, r0, t_mu - scale0 * r0 @ u_mu, COARSE_ITERATIONS)
        d, _ = tree.query(s * coarse @ rot.T + t)
        results.append([float(np.median(d)) / size, s, rot, t])
    results.sort(key=lambda r: r[0])
    for r in results[:REFINED]:
        r[1:] = _icp(pts, points, tree, *r[1:], ICP_ITERATIONS)
        r[0] = float(np.median(tree.query(r[1] * pts @ r[2].T + r[3])[0])) / size
    results[:REFINED] = sorted(results[:REFINED], key=lambda r: r[0])
    best = results[0]
    distinct = [r for r in results[1:] if _angle(r[2], best[2]) > np.radians(30)]
    runner = distinct[0][0] if distinct else np.inf
    if landmarks is not None:
        centre, radius = _region_ball(template, landmarks)
        allowed = np.linalg.norm(points - centre, axis=1) < radius  # the face proper
        best[1:] = _icp_plane(pts, points, normals, tree, *best[1:], PLANE_ITERATIONS, allowed)
    d, _ = tree.query(best[1] * pts @ best[2].T + best[3])
    inliers = float((d < 0.02 * size).mean())
    # invert: template -> user is x -> (R^T (x - t)) / s
    inv = Similarity(1.0 / best[1], best[2].T, -(best[2].T @ best[3]) / best[1])
    unsure = best[0] > UNSURE_RESIDUAL or runner < UNSURE_GAP * best[0]
    return AutoAlignment(inv, best[0], runner, bool(unsure), inliers)


def _region_ball(template: np.ndarray, landmarks: np.ndarray) -> tuple[np.ndarray, float]:
    lm = template[landmarks]
    centre = lm.mean(0)
    return centre, FACE_RADIUS * float(np.linalg.norm(lm - centre, axis=1).max())


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(a @ b.T) - 1) / 2, -1.0, 1.0)))
