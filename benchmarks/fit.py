"""The fitting benchmark, one command: ``python -m benchmarks.fit [--quick] [--nricp] [--out DIR]``.

Accuracy: an ICT-FaceKit identity (neutral + identity modes x N(0, 1)) re-meshed to other topologies
(:mod:`benchmarks.fit_data`), moved to another pose, fitted (:func:`facemotion_runtime.fit.fit_face`) and
animated through the fit (animate the fitted template, map to the user's vertices), against the same
sequence animated on the identity in its own topology and carried to the re-meshed vertices by the known
correspondence (closest point on the identity): the error is the fit and the transfer alone. Both
animations are the bundle's own pipeline, ``FaceMotion.generate``: on the identity in the ICT topology
(the ground truth) and on the fitted face (``mesh=fitted``). Speed: a 50,000-vertex fit on 1 thread, and generate() on a fitted face vs
on the template, side by side. Writes ``docs/results/fit.json``, ``docs/fit.md``, ``docs/img/fit_*.png``
(``--quick``: fewer meshes, to ``--out`` or a temporary folder, never to docs/).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from facemotion_runtime.api import FaceMotion
from facemotion_runtime.fit import fit_face
from facemotion_runtime.fit_surface import Surface
from facemotion_runtime.mesh_io import Mesh

from . import fit_data
from .fit_data import ICT, REPO, SEQUENCE

GOALS = {"mean_mm": 0.3, "p95_mm": 1.0, "fit_50k_s": 60.0}
OTHER_IDENTITIES = (2, 3)  # seeds of the heads the automatic alignment is also measured on
POSE_AXIS, POSE_DEG, POSE_SHIFT = np.array([0.3, 1.0, 0.2]), 25.0, np.array([30.0, -50.0, 200.0])


def _pose() -> tuple[np.ndarray, np.ndarray]:
    a = POSE_AXIS / np.linalg.norm(POSE_AXIS)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    th = np.radians(POSE_DEG)
    return np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k, POSE_SHIFT


def _blend(frames: np.ndarray, faces: np.ndarray, hits) -> np.ndarray:
    return np.einsum("mj,tmjk->tmk", hits.barycentric, frames[:, faces[hits.triangles]])


def measure(name, uv, uf, head, ict, template, tlm, animate, gt_frames, landmarks="points", seed=0,
            animate_fitted=None) -> dict:
    """Fit one re-meshed head and compare its animation with the ground truth (see the module docstring).

    ``animate_fitted(fitted) -> (T, M, 3)``: the animation through the fit (default: ``animate`` the
    fitted template, then :meth:`FittedFace.map`); the benchmark passes ``FaceMotion.generate(mesh=fitted)``.
    """
    rot, shift = _pose()
    gt = uv[None] + _blend(gt_frames - head[None], ict.faces, Surface(head, ict.faces).nearest(uv))
    gt_user = gt @ rot.T + shift
    user = uv @ rot.T + shift
    lms = None
    if landmarks != "auto":
        lms = head[ict.landmarks] @ rot.T + shift
        if landmarks == "noisy":
            lms = lms + np.random.default_rng(seed).normal(0.0, 1.0, lms.shape)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fitted = fit_face(template, tlm, Mesh(user, uf), lms)
    fit_s = time.perf_counter() - t0
    ours = fitted.map(animate(fitted.template)) if animate_fitted is None else animate_fitted(fitted)
    err = np.linalg.norm(ours - gt_user, axis=-1)
    print(f"  {name:24s} {len(uv):6d} v  mean {err.mean():.3f}  p95 {np.percentile(err, 95):.3f}  "
          f"max {err.max():.2f} mm  fit {fit_s:.1f} s", file=sys.stderr)
    return {"mean_mm": float(err.mean()), "p95_mm": float(np.percentile(err, 95)), "max_mm": float(err.max()),
            "over_1mm": int((err.mean(0) > 1.0).sum()),
            "vertices": len(uv), "triangles": len(uf), "landmarks": landmarks, "fit_s": round(fit_s, 2),
            "warnings": [str(w.message) for w in caught], "_per_vertex": err.mean(0), "_mesh": (uv, uf)} \
        | ({"unsure": bool(fitted.report["unsure"]), "landmark_shift_mm": fitted.report["landmark_shift_mm"]}
           if landmarks == "auto" else {})


@contextlib.contextmanager
def _nricp():
    """Swap the registration for trimesh's nricp_amberg (default schedule), for the comparison row."""
    import facemotion_runtime.fit as fit_module
    import trimesh
    from facemotion_runtime.fit_register import Registration
    from trimesh.registration import nricp_amberg

    original = fit_module.register

    def register(x0, faces, target, landmarks, targets, **_):
        v = nricp_amberg(trimesh.Trimesh(x0, faces, process=False), target.mesh, source_landmarks=landmarks,
                         target_positions=targets)
        return Registration(v, target.nearest(v).distances, np.ones(len(v), bool))

    fit_module.register = register
    try:
        yield
    finally:
        fit_module.register = original


def speed(ict, head, template, tlm, fm, large: bool) -> dict:
    """Fit time of a 50k-vertex head on 1 thread; generate() on the template vs on a fitted face."""
    from threadpoolctl import threadpool_limits

    out = {}
    rot, shift = _pose()
    if large:
        v, f = fit_data.subdivided_to(head, ict.faces, 50_000)
        with threadpool_limits(1):
            t0 = time.perf_counter()
            fit_face(template, tlm, Mesh(v @ rot.T + shift, f), head[ict.landmarks] @ rot.T + shift)
            out["fit_50k"] = {"vertices": len(v), "seconds": round(time.perf_counter() - t0, 2), "threads": 1}
        print(f"  fit {len(v)} vertices, 1 thread: {out['fit_50k']['seconds']} s", file=sys.stderr)
    import trimesh

    face = fm.face
    sv, sf = trimesh.remesh.subdivide(face.vertices, face.faces)
    fitted = fit_face(face, fm.landmark_indices, Mesh(np.asarray(sv), np.asarray(sf)),
                      np.arange(len(face.vertices))[fm.landmark_indices])
    labels, reps = list(SEQUENCE), 5
    times = {"template": [], "fitted": [], "map": []}
    for _ in range(reps):  # side by side, interleaved
        t0 = time.perf_counter()
        seq = fm.generate(labels, seed=0, frames=30)
        times["template"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fm.generate(labels, mesh=fitted, seed=0, frames=30)
        times["fitted"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fitted.map(seq.vertices)
        times["map"].append(time.perf_counter() - t0)
    frames = seq.num_frames
    ms = {k: 1000 * statistics.median(v) / frames for k, v in times.items()}
    out["animation"] = {"template_vertices": len(face.vertices), "fitted_vertices": fitted.num_vertices,
                        "frames": frames, "repeats": reps, "ms_per_frame": {k: round(v, 4) for k, v in ms.items()},
                        "overhead_ms_per_frame": round(ms["fitted"] - ms["template"], 4)}
    print(f"  generate ms/frame: template {ms['template']:.3f}, fitted {ms['fitted']:.3f}, map {ms['map']:.3f}",
          file=sys.stderr)
    return out


def run(quick: bool = False, nricp: bool = False, out: Path | None = None) -> dict:
    ict = ICT()
    fm = FaceMotion.load(threads=1)
    if len(fm.face.vertices) != len(ict.neutral) or not np.array_equal(fm.face.faces, ict.faces):
        raise SystemExit("the fit benchmark needs the ICT-FaceKit default bundle in models/ (the ground truth is "
                         "the bundle's own animation on an ICT identity)")
    template, tlm, source = fm.face, fm.landmark_indices, "bundle"
    animate = fit_data.bundle_animation(fm)  # FaceMotion.generate on a mesh in the ICT topology

    def through_fit(fitted):  # FaceMotion.generate on the fitted face: the user's topology
        return fm.generate(list(SEQUENCE), mesh=fitted, seed=0, frames=fit_data.FRAMES).vertices

    head = fit_data.identity(ict, seed=1)
    gt_frames = animate(head)
    meshes = fit_data.remeshings(head, ict.faces, ict.landmarks, large=not quick)
    if quick:
        meshes = {k: meshes[k] for k in ("decimated_80", "holes_cropped")}
    print(f"fit benchmark: animation {source}, {len(gt_frames)} frames", file=sys.stderr)

    def row(name, v, f, **kw):
        return measure(name, v, f, head, ict, template, tlm, animate, gt_frames, animate_fitted=through_fit, **kw)

    rows = {name: row(name, v, f) for name, (v, f) in meshes.items()}
    base = "decimated_80" if quick else "decimated_50"
    rows[f"{base}+noisy_landmarks"] = row(f"{base}+noisy_landmarks", *meshes[base], landmarks="noisy")
    for name, (v, f) in meshes.items():  # no landmarks: the automatic alignment on every re-meshing
        rows[f"{name}+auto_alignment"] = row(f"{name}+auto_alignment", v, f, landmarks="auto")
    if nricp:
        with _nricp():
            rows[f"{base}+nricp_amberg"] = row(f"{base}+nricp_amberg", *meshes[base])
    others = {}  # the automatic alignment on other identities (heads further from the template's)
    for seed in () if quick else OTHER_IDENTITIES:
        other = fit_data.identity(ict, seed=seed)
        v, f = fit_data.remeshings(other, ict.faces, ict.landmarks, large=False)[base]
        name = f"identity_{seed}/{base}+auto_alignment"
        others[name] = measure(name, v, f, other, ict, template, tlm, animate, animate(other), landmarks="auto",
                               animate_fitted=through_fit)
    result = {"animation": source, "sequence": list(SEQUENCE), "frames": len(gt_frames), "identity_seed": 1,
              "pose": {"axis": POSE_AXIS.tolist(), "degrees": POSE_DEG, "shift_mm": POSE_SHIFT.tolist()},
              "goals": GOALS, "remeshings": {k: {q: w for q, w in r.items() if not q.startswith("_")}
                                             for k, r in rows.items()},
              "other_identities_auto": {k: {q: w for q, w in r.items() if not q.startswith("_")}
                                        for k, r in others.items()},
              "speed": speed(ict, head, template, tlm, fm, large=not quick)}
    folder = Path(out) if out is not None else (Path(tempfile.mkdtemp()) if quick else REPO / "docs")
    from .fit_report import write_report

    write_report(result, rows, folder)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.fit", description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="two meshes, no 50k timing; never writes docs/")
    ap.add_argument("--nricp", action="store_true", help="also fit with trimesh's nricp_amberg (slow)")
    ap.add_argument("--out", type=Path, default=None, help="folder for fit.md, results/ and img/ (default docs/)")
    args = ap.parse_args(argv)
    r = run(args.quick, args.nricp, args.out)
    print(json.dumps({k: {q: round(w, 3) for q, w in v.items() if q in ("mean_mm", "p95_mm")}
                      for k, v in r["remeshings"].items()}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

