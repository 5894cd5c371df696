"""Fit the bundled face to a user's mesh of any topology (the ``[fit]`` extra: scipy, rtree).

:func:`fit_face` runs the stages, each in its own module:

1. read and check the mesh (:func:`load_user_mesh`): units to mm, UVs kept, a disconnected mesh is
   registered on its largest piece (said in a :class:`FitWarning`), a mostly non-manifold one refused;
2. the similarity template -> mesh (:mod:`~.fit_align`): Umeyama on 68 landmarks (indices or points),
   or the automatic alignment, which warns when it is unsure;
3. non-rigid registration of the template onto the mesh (:mod:`~.fit_register`), landmarks pulled to theirs;
   without landmarks it runs twice: the 68 landmarks the first registration found are then taken as
   given (a new similarity, then a registration that pulls them): a similarity of two different heads
   leaves the mouth and the jaw a few mm apart, and the second pass brings them closer (docs/fit.md);
4. the correspondence (:mod:`~.fit_surface`): each user vertex -> the closest point of the fitted template
   (a triangle, barycentric weights and the small offset left), stored in a :class:`~.fitted.FittedFace`.

A mesh that is not a face (too few of its points near the aligned template, or landmarks that no
similarity brings onto the template's) is refused with a :class:`~.errors.FitError`.
"""

from __future__ import annotations

import os
import time
import warnings
from dataclasses import dataclass

import numpy as np

from .errors import FitError
from .fit_align import UNSURE_GAP, Similarity, auto_align, check_landmarks, read_landmarks, umeyama
from .fit_register import SCHEDULE, register, vertex_normals
from .fit_surface import Surface
from .fitted import FittedFace
from .mesh_io import Mesh, check_vertices, read_mesh

MIN_VERTICES = 100
MAX_NONMANIFOLD = 0.05  # fraction of edges shared by more than two triangles above which a mesh is refused
LANDMARK_RESIDUAL = 0.2  # RMS landmark residual after the similarity / landmark spread, above: refused
FACE_INLIERS = 0.6  # fraction of the mesh within 2 % of the template's size after alignment, below: refused
MATCH_FRACTION = 0.02


class FitWarning(UserWarning):
    """The fit went ahead but did something the user should know (unsure alignment, repaired mesh)."""


@dataclass
class UserMesh:
    """The user's mesh in mm, its UVs, and the vertices and triangles the registration uses."""

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    fit_faces: np.ndarray  # triangles of the largest connected piece
    notes: list[str]


def _read_uv(path: str | os.PathLike, num_vertices: int) -> np.ndarray | None:
    import trimesh

    try:
        loaded = trimesh.load(path, process=False, maintain_order=True)
        uv = getattr(getattr(loaded, "visual", None), "uv", None)
    except Exception:  # the geometry was read already; UVs are optional
        return None
    return np.asarray(uv, np.float64) if uv is not None and len(uv) == num_vertices else None


def load_user_mesh(mesh: str | os.PathLike | Mesh, units_scale: float = 1.0) -> UserMesh:
    """Read and check a mesh to fit (see the module docstring); ``units_scale`` is mm per unit."""
    m = mesh if isinstance(mesh, Mesh) else read_mesh(mesh)
    uv = None if isinstance(mesh, Mesh) else _read_uv(mesh, len(m.vertices))
    name = "the mesh" if isinstance(mesh, Mesh) else str(mesh)
    v, f = check_vertices(m.vertices, name).astype(np.float64) * units_scale, np.asarray(m.faces, np.int64)
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
        raise FitError(f"{name} needs (F, 3) triangles into its {len(v)} vertices, got faces of shape {f.shape}")
    if len(v) < MIN_VERTICES:
        raise FitError(f"{name} has only {len(v)} vertices; fitting needs a face mesh of at least {MIN_VERTICES}")
    notes: list[str] = []
    edges = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    uniq, counts = np.unique(edges, axis=0, return_counts=True)
    over = int((counts > 2).sum())
    if over > MAX_NONMANIFOLD * len(uniq):
        raise FitError(f"{name} is not a surface: {over} of {len(uniq)} edges are shared by more than two "
                       "triangles; clean it (e.g. merge duplicates, remove internal faces) and fit again")
    if over:
        notes.append(f"{over} non-manifold edges kept (the registration only needs closest points)")
    labels = _components(uniq, len(v))
    used = np.unique(f)
    sizes = np.bincount(labels[used], minlength=labels.max() + 1)
    if (sizes > 0).sum() > 1:
        big = int(np.argmax(sizes))
        keep = labels[f[:, 0]] == big
        notes.append(f"the mesh has {(sizes > 0).sum()} disconnected pieces: registered on the largest "
                     f"({sizes[big]} of {len(used)} vertices); the others follow the nearest part of the face")
        fit_faces = f[keep]
    else:
        fit_faces = f
    return UserMesh(v, f, uv, fit_faces, notes)


def _components(edges: np.ndarray, n: int) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[1]


def landmark_similarity(template_lm: np.ndarray, user_lm: np.ndarray) -> Similarity:
    """Umeyama template landmarks -> user landmarks, refused when no similarity makes them agree."""
    sim = umeyama(template_lm, user_lm)
    spread = np.sqrt(((user_lm - user_lm.mean(0)) ** 2).sum(1).mean())
    rms = np.sqrt(((sim.apply(template_lm) - user_lm) ** 2).sum(1).mean())
    if not spread > 0 or rms > LANDMARK_RESIDUAL * spread:
        raise FitError(f"the 68 landmarks do not match the face's (RMS {rms:.1f} mm after the best similarity, "
                       f"{100 * rms / max(spread, 1e-12):.0f} % of their spread): check they are in Multi-PIE "
                       "68 order and belong to this mesh")
    return sim


def fit_face(template: Mesh, landmark_indices: np.ndarray, mesh: str | os.PathLike | Mesh,
             landmarks=None, *, units_scale: float = 1.0, schedule=SCHEDULE, progress: bool = False) -> FittedFace:
    """Register ``template`` (the bundled face, mm) onto ``mesh`` and return the :class:`FittedFace`.

    ``landmarks``: None (automatic alignment), a file path, or an array of 68 vertex indices of ``mesh``
    or 68 points (in the mesh's units).
    """
    check_fit_extra()
    from scipy.spatial import cKDTree

    start = time.perf_counter()
    user = load_user_mesh(mesh, units_scale)
    for note in user.notes:
        warnings.warn(note, FitWarning, stacklevel=3)
    tv = np.asarray(template.vertices, np.float64)
    tlm = np.asarray(landmark_indices, np.int64)
    used = np.unique(user.fit_faces)
    report: dict = {"notes": user.notes, "user_vertices": len(user.vertices)}
    user_lm = None
    if landmarks is not None:
        lm = read_landmarks(landmarks, len(user.vertices)) if isinstance(landmarks, (str, os.PathLike)) \
            else check_landmarks(landmarks, len(user.vertices))
        user_lm = user.vertices[lm] if lm.ndim == 1 else lm * units_scale
        sim = landmark_similarity(tv[tlm], user_lm)
        report["alignment"] = "landmark indices" if lm.ndim == 1 else "landmark points"
    else:
        auto = auto_align(tv, np.asarray(template.faces), user.vertices, user.fit_faces, tlm)
        sim = auto.similarity
        report.update(alignment="automatic", alignment_residual=auto.residual, runner_up=auto.runner_up,
                      unsure=auto.unsure)
        if auto.unsure and auto.inliers >= FACE_INLIERS:
            warnings.warn(_unsure_message(auto), FitWarning, stacklevel=3)
    bar = _bar(progress, sum(s[-1] for s in schedule) * (1 if user_lm is not None else 2))
    step = None if bar is None else (lambda i, n: bar.update(1))
    rot, shift, user_c, x0 = _aligned(sim, user, tv, used, user_lm is not None, report)
    reg = register(x0, template.faces, Surface(user_c, user.fit_faces), tlm if user_lm is not None else None,
                   None if user_lm is None else (user_lm - shift) @ rot, schedule=schedule, progress=step)
    if user_lm is None:  # automatic: the registration's landmarks, taken as given, align and register again
        report["landmark_shift_mm"] = float(np.median(np.linalg.norm(reg.vertices[tlm] - x0[tlm], axis=1)))
        user_lm = reg.vertices[tlm] @ rot.T + shift
        sim = umeyama(tv[tlm], user_lm)
        rot, shift, user_c, x0 = _aligned(sim, user, tv, used, False, report)
        reg = register(x0, template.faces, Surface(user_c, user.fit_faces), tlm, (user_lm - shift) @ rot,
                       schedule=schedule, progress=step)
    if bar is not None:
        bar.close()
    hits = Surface(reg.vertices, template.faces).nearest(user_c, vertex_normals(user_c, user.faces))
    corners = np.asarray(template.faces)[hits.triangles]
    offsets = user_c - np.einsum("ij,ijk->ik", hits.barycentric, reg.vertices[corners])
    _, user_landmarks = cKDTree(user_c).query(reg.vertices[tlm])
    report.update(fit_seconds=round(time.perf_counter() - start, 2), scale=sim.scale,
                  template_to_mesh_mm={"median": float(np.median(reg.distances[reg.matched])) if reg.matched.any()
                                       else None, "matched": float(reg.matched.mean())},
                  mesh_to_template_mm={"mean": float(hits.distances.mean()),
                                       "p95": float(np.percentile(hits.distances, 95))})
    return FittedFace(user.vertices, user.faces, reg.vertices, template.topology_hash, corners,
                      hits.barycentric, offsets, user_landmarks, user.uv, report, rotation=rot, translation=shift)


def _unsure_message(auto) -> str:
    """Why an automatic alignment is unsure, and how to give landmarks instead."""
    if auto.runner_up < UNSURE_GAP * auto.residual:
        why = (f"another orientation fits almost as well ({auto.runner_up / max(auto.residual, 1e-12):.2f}x the "
               "best one's gap), so the face may be turned the wrong way")
    else:
        why = (f"this head's shape differs from the bundled face's (a median gap of {100 * auto.residual:.2f} % "
               "of its size after the best similarity), so the mouth and jaw may land a few mm off and the "
               "animation be off there by about 1 mm")
    return (f"the automatic alignment is unsure: {why}; check the result, or give 68 landmarks for an accurate "
            "fit: --landmarks FILE (API: landmarks=), 68 vertex indices or x y z points in Multi-PIE order "
            "(.json, .npy or .txt)")


def _aligned(sim: Similarity, user: UserMesh, tv: np.ndarray, used: np.ndarray, given: bool, report: dict):
    """(rotation, translation, the user's mesh in the template's frame, the scaled template), refused when
    the mesh is not near the aligned template.

    Work happens in the template's frame (the models animate in it): the user's mesh rotated and moved
    onto the template, keeping its own size; outputs are rotated back by the FittedFace.
    """
    from scipy.spatial import cKDTree

    rot, shift = sim.rotation, sim.translation
    user_c = (user.vertices - shift) @ rot
    x0 = sim.scale * tv
    size = float(np.linalg.norm(x0.max(0) - x0.min(0)))
    d, _ = cKDTree(x0).query(user_c[used])
    inliers = float((d < MATCH_FRACTION * size).mean())
    report["aligned_inliers"] = inliers
    if inliers < FACE_INLIERS:
        raise FitError(f"this does not look like a face: only {100 * inliers:.0f} % of the mesh lies near the "
                       "aligned template" + ("" if given else "; if it is a face, give 68 landmarks "
                                             "(--landmarks FILE: 68 vertex indices or x y z points)"))
    return rot, shift, user_c, x0


def _bar(progress: bool, total: int):
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, desc="fitting", unit="step", leave=False)


def check_fit_extra() -> None:
    """Raise a clear error when the ``[fit]`` extra (scipy, rtree) is missing."""
    missing = []
    for module in ("scipy", "rtree"):
        try:
            __import__(module)
        except ImportError:
            missing.append(module)
    if missing:
        raise FitError(f"fitting needs {', '.join(missing)}: pip install 'facemotion-runtime[fit]'")
