"""Decoder quality of a shipped bundle before / after its refinements: landmark residual, roughness, error.

For each decoder kind of a models folder, on held-out frames of new synthetic subjects with clean ground
truth (the frames :mod:`export.build_kinds` scores the kinds on: :func:`training.data.synth.heldout.
heldout_frames`, 4 subjects, every 6th frame, seed 1000), through the runtime
(:func:`facemotion_runtime.decoder_open.open_decoder`), ``before`` (``refine=False``: the decoder as trained)
and ``after`` (as the bundle ships it: S2D-Dec's smoothing steps and the landmark fit):

* ``dense_mm``: mean per-vertex error; ``off_landmark_mm``: the same over the non-landmark vertices;
  ``worse_vertices``: fraction of vertices whose mean error rose from before to after, ``vertex_rise_mm``
  the 99th percentile and the largest of those per-vertex rises;
* ``landmark_residual_mm``: ``max`` and ``mean`` of |decoded landmark vertex - requested landmark| (mm);
* ``roughness_ratio``: mean over frames of ``mean |L d| / mean |d|`` (uniform graph Laplacian, the moving
  vertices of the truth, > 0.1 mm) of the decoded field over the same of the true field
  (:class:`facemotion_runtime.surface_smooth.MeshLaplacian`).

Writes ``decoder_quality`` into ``docs/results/s2d.json`` (the other keys kept), the close-up picture
``docs/img/s2d_smooth_<rig>.png`` (mouth and cheeks of a high_smile and a mouth_open frame: truth, S2D-Dec
before, after) and the section of ``docs/s2d.md`` between its ``decoder-quality`` markers::

    python -m benchmarks.decoder_quality [--models models] [--rig ict]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.decoder_open import open_decoder
from facemotion_runtime.models import ModelBundle
from facemotion_runtime.surface_smooth import MeshLaplacian

from training.data.rig_files import repo_root
from training.s2d.report_md import MARK, splice

PICTURE_LABELS = ("high_smile", "mouth_open")
GENERATED = (["neutral", "mouth_open"], 15)  # issue 14's measure: 15 frames of a generated neutral -> mouth_open
TIMING_FRAMES, TIMING_REPEATS = 64, 5


def measure(bundle: ModelBundle, held) -> tuple[dict, dict]:
    """(scores {kind: {before, after}}, decoded {kind: {before, after}} of the picture frames)."""
    lm = np.asarray(bundle.decoder_contract.landmarks, np.int64)
    lap = MeshLaplacian(bundle.face.faces, bundle.decoder_contract.num_vertices)
    truth = held.dense
    moving = np.linalg.norm(truth, axis=-1) > 0.1
    true_rough = float(lap.roughness(truth, moving).mean())
    off = np.ones(truth.shape[1], bool)
    off[lm] = False
    pics = picture_frames(held)
    scores, decoded = {}, {}
    for kind in bundle.decoder_kinds:
        scores[kind], decoded[kind], vertex_err = {}, {}, {}
        for stage, refine in (("before", False), ("after", True)):
            dec = open_decoder(bundle, kind, refine=refine)
            out = dec.decode(held.landmark)
            err = np.linalg.norm(out - truth, axis=-1)
            res = np.linalg.norm(out[:, lm] - held.landmark, axis=-1)
            vertex_err[stage] = err.mean(0)
            scores[kind][stage] = {
                "dense_mm": round(float(err.mean()), 5), "off_landmark_mm": round(float(err[:, off].mean()), 5),
                "landmark_residual_mm": {"max": round(float(res.max()), 5), "mean": round(float(res.mean()), 5)},
                "roughness_ratio": round(float(lap.roughness(out, moving).mean()) / true_rough, 3)}
            decoded[kind][stage] = out[pics]
        rise = vertex_err["after"] - vertex_err["before"]
        scores[kind]["worse_vertices"] = round(float(np.mean(rise > 1e-6)), 4)
        scores[kind]["vertex_rise_mm"] = {"p99": round(float(np.percentile(rise, 99)), 5),
                                          "max": round(float(rise.max()), 5)}
    scores["true_roughness"] = round(true_rough, 5)
    generated_residuals(bundle, scores)
    decode_times(bundle, held.landmark[:TIMING_FRAMES], scores)
    return scores, {"frames": pics, "truth": truth[pics], **decoded}


def generated_residuals(bundle: ModelBundle, scores: dict) -> None:
    """``generated_landmark_residual_mm`` (max) of each kind on the generator's own :data:`GENERATED` track."""
    from facemotion_runtime import FaceMotion

    fm = FaceMotion(bundle)
    track, _ = fm.landmark_track(GENERATED[0], seed=0, frames=GENERATED[1])
    x = (track - fm.face.vertices[fm.landmark_indices]).astype(np.float32)
    lm = np.asarray(bundle.decoder_contract.landmarks, np.int64)
    for kind in bundle.decoder_kinds:
        for stage, refine in (("before", False), ("after", True)):
            out = open_decoder(bundle, kind, refine=refine).decode(x)
            scores[kind][stage]["generated_landmark_residual_mm"] = round(
                float(np.linalg.norm(out[:, lm] - x, axis=-1).max()), 5)


def decode_times(bundle: ModelBundle, x: np.ndarray, scores: dict) -> None:
    """``decode_ms_per_frame``: median of :data:`TIMING_REPEATS` decodes of ``x``, before and after interleaved
    (side by side in one run, one decoder thread)."""
    for kind in bundle.decoder_kinds:
        decs = {stage: open_decoder(bundle, kind, refine=stage == "after") for stage in ("before", "after")}
        times: dict[str, list[float]] = {"before": [], "after": []}
        for _ in range(TIMING_REPEATS + 1):
            for stage, dec in decs.items():
                t0 = time.perf_counter()
                dec.decode(x)
                times[stage].append(time.perf_counter() - t0)
        for stage, t in times.items():  # the first round warms up
            scores[kind][stage]["decode_ms_per_frame"] = round(1000 * float(np.median(t[1:])) / len(x), 2)


def picture_frames(held) -> np.ndarray:
    """Index of the strongest frame of each :data:`PICTURE_LABELS` take of the first subject."""
    labels = np.asarray(held.labels)
    out = []
    for name in PICTURE_LABELS:
        idx = np.flatnonzero((labels == name) & (held.subject == 0))
        if len(idx):
            out.append(int(idx[np.argmax(np.linalg.norm(held.dense[idx], axis=-1).mean(1))]))
    return np.asarray(out, np.int64)


def close_up(bundle: ModelBundle, held, decoded: dict, path: Path) -> Path:
    """Shaded close-ups of the mouth and cheeks: rows = frames, columns = truth, S2D before, after."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from facemotion_runtime.preview import render

    faces = np.asarray(bundle.face.faces)
    neutral = held.neutrals[0]
    lm = np.asarray(held.landmarks)
    mouth = neutral[lm[48:68]]
    lo, hi = mouth.min(0) - np.array([38.0, 20.0, 0]), mouth.max(0) + np.array([38.0, 34.0, 0])
    keep = np.all((neutral[:, :2] >= lo[:2]) & (neutral[:, :2] <= hi[:2]), axis=1) & (neutral[:, 2] > mouth[:, 2].min() - 25)
    sub = faces[keep[faces].all(1)]
    cols = [("truth", decoded["truth"]), ("S2D-Dec as trained", decoded["s2d"]["before"]),
            ("S2D-Dec smoothed + landmark fit", decoded["s2d"]["after"])]
    rows = len(decoded["frames"])
    fig, axes = plt.subplots(rows, 3, figsize=(10.5, 3.6 * rows), squeeze=False)
    for r, frame in enumerate(decoded["frames"]):
        fit = (neutral + decoded["truth"][r])[keep]
        for c, (title, fields) in enumerate(cols):
            img = render(neutral + fields[r], sub, size=(440, 360), fit=fit, view=18.0)
            axes[r, c].imshow(img)
            axes[r, c].set_axis_off()
            axes[r, c].set_title(f"{held.labels[frame]}: {title}", fontsize=9)
    fig.suptitle("Mouth and cheeks, held-out subject (shaded, light from the upper left)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)
    return path


def section(rig: str, q: dict) -> str:
    """The markdown of the docs/s2d.md section (between :data:`MARK`)."""
    s = q["scores"]
    lines = [MARK[0], f"\n## Decoder refinements: landmark fit and smoothing (rig `{rig}`, shipped bundle)\n",
             f"`{q['command']}` on {q['frames']} held-out frames ({q['subjects']} new subjects, clean truth), "
             "through the runtime. *before* = the decoder as trained, *after* = as the bundle ships it "
             f"(default kind: `{q['default']}`). Landmark fit: `landmark_fit.npz`, length "
             f"{q['refine'].get('length_mm', '-')} mm; S2D-Dec smoothing: "
             f"{(q['refine'].get('smooth') or {}).get('iterations', 0)} step(s) of "
             f"{(q['refine'].get('smooth') or {}).get('step', 0)}. Roughness ratio = decoded / true roughness "
             f"(mean |L d| / mean |d| over moving vertices; truth {s['true_roughness']:.4f}). Generated = the "
             f"largest landmark residual on the generator's own {GENERATED[1]}-frame `{' -> '.join(GENERATED[0])}`. "
             f"ms/frame: median of {TIMING_REPEATS} decodes of {TIMING_FRAMES} frames, before and after "
             "interleaved, one thread, on the shared 2-core machine.\n",
             "| kind | dense mm before | after | off-landmark mm after | landmark residual max / mean mm before |"
             " after | generated before / after mm | roughness ratio before | after | vertices worse (p99 / max rise mm) |"
             " ms/frame before | after |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind in sorted(k for k in s if isinstance(s[k], dict)):
        b, a = s[kind]["before"], s[kind]["after"]
        lines.append(f"| {kind} | {b['dense_mm']:.4f} | {a['dense_mm']:.4f} | {a['off_landmark_mm']:.4f} | "
                     f"{b['landmark_residual_mm']['max']:.3f} / {b['landmark_residual_mm']['mean']:.3f} | "
                     f"{a['landmark_residual_mm']['max']:.4f} / {a['landmark_residual_mm']['mean']:.4f} | "
                     f"{b['generated_landmark_residual_mm']:.3f} / {a['generated_landmark_residual_mm']:.4f} | "
                     f"{b['roughness_ratio']:.2f} | {a['roughness_ratio']:.2f} | {100 * s[kind]['worse_vertices']:.1f} % "
                     f"({s[kind]['vertex_rise_mm']['p99']:.3f} / {s[kind]['vertex_rise_mm']['max']:.3f}) | "
                     f"{b['decode_ms_per_frame']:.1f} | {a['decode_ms_per_frame']:.1f} |")
    lines.append(f"\n![mouth and cheeks before / after](img/{q['picture']})\n")
    lines.append(MARK[1])
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    from export.build_kinds import HELDOUT_FRAME_STEP, HELDOUT_SUBJECTS
    from training.data.synth.heldout import HELDOUT_SEED, heldout_frames
    from training.data.synth.presets import get_preset, get_rig

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=repo_root() / "models")
    ap.add_argument("--rig", default="ict")
    ap.add_argument("--preset", default="coma-emotions")
    ap.add_argument("--docs", type=Path, default=repo_root() / "docs")
    a = ap.parse_args(argv)
    bundle = ModelBundle.load(a.models, threads=1)
    preset = get_preset(a.preset)
    held = heldout_frames(get_rig(a.rig), preset.labels, preset.recipes, subjects=HELDOUT_SUBJECTS,
                          seed=HELDOUT_SEED, frame_step=HELDOUT_FRAME_STEP)
    print(f"{len(held)} held-out frames", file=sys.stderr)
    scores, decoded = measure(bundle, held)
    picture = f"s2d_smooth_{a.rig}.png"
    close_up(bundle, held, decoded, a.docs / "img" / picture)
    refine = bundle.decoders.get("scores", {}).get("fit", {}).get("refine", {})
    q = {"command": "python -m benchmarks.decoder_quality " + " ".join(argv if argv is not None else sys.argv[1:]),
         "frames": len(held), "subjects": HELDOUT_SUBJECTS, "frame_step": HELDOUT_FRAME_STEP, "seed": HELDOUT_SEED,
         "default": bundle.default_decoder, "shipped": {"default": bundle.default_decoder, "kinds": {
             k: bundle.decoders["kinds"][k] for k in bundle.decoder_kinds}},
         "refine": {k: v for k, v in refine.items() if k != "search"}, "scores": scores, "picture": picture}
    path = a.docs / "results" / "s2d.json"
    data = json.loads(path.read_text()) if path.is_file() else {}
    data.setdefault("decoder_quality", {})[a.rig] = q
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=1) + "\n")
    md = a.docs / "s2d.md"
    with atomic_path(md) as tmp:
        tmp.write_text(splice(md.read_text() if md.is_file() else "", section(a.rig, q)))
    print(json.dumps(scores, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
