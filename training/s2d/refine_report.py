"""The refinements' outputs (``python -m training.s2d.evaluate --refine``): the ``refinements`` key of
``docs/results/s2d.json`` and the marked block :data:`REFINE_MARK` of ``docs/s2d.md``.

Only these two are written, merged into what is there (other rigs / protocols measured earlier stay), so a
refinement run on a subset of the protocols leaves Tables 1-4 as they are. JSON:
``{"settings": ..., rig: {protocol: {method: {variant: {mean_mm, std_mm, frames, landmark_residual_max_mm,
landmark_residual_mean_mm, roughness, true_roughness, roughness_ratio}}}}}``.
"""

from __future__ import annotations

import json
from pathlib import Path

from facemotion_runtime._atomic import atomic_path

from . import refine as R
from .report_md import EXTRAS, PROTOCOLS, REFINE_MARK, splice


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def refinements(state: dict, settings, old: dict | None = None) -> dict:
    """The ``refinements`` JSON of this run's ``state["refined"]`` merged into ``old``."""
    out = {k: v for k, v in (old or {}).items()}
    for rig, protos in state.get("refined", {}).items():
        for proto, methods in protos.items():
            out.setdefault(rig, {})[proto] = {m: {v: rs.summary() for v, rs in vs.items()} for m, vs in methods.items()}
            info = state["info"].get(rig, {}).get(proto, {})
            out[rig][proto]["_splits"] = list(info.get("splits", []))
            out[rig][proto]["_seconds"] = {m: round(v) for m, v in info.get("seconds", {}).items()}  # fit + test
    out["settings"] = {**R.settings(), "command": getattr(settings, "command", ""),
                       "s2d_config": dict(settings.s2d_config), "n3dmm_config": dict(settings.n3dmm_config),
                       "coma_step": settings.coma_step, "emo_step": settings.emo_step, "folds": settings.folds}
    return out


def section(ref: dict) -> str:
    """The markdown block of the ``refinements`` JSON ``ref``."""
    st = ref.get("settings", {})
    lines = [REFINE_MARK[0], "\n## Refinements on the tables: + landmark fit, + smoothing (issue 14, goals 3-4)\n",
             f"`{st.get('command', 'python -m training.s2d.evaluate --refine')}`. Each method retrained as in Tables "
             "1-4 (same data, splits and settings; S2D-Dec "
             f"{st.get('s2d_config')}), then scored on the same test frames three ways, from the same predictions: "
             "*as trained*; *+ landmark fit* (`decoded + W (target - decoded[landmarks])`, `W` the screened harmonic "
             f"weights of the training subjects' mean neutral, {st.get('length_mm', R.LENGTH_MM):g} mm, float16 as the "
             "bundle ships it); and for S2D-Dec *+ smoothing + landmark fit* "
             f"({st.get('smooth', list(R.SMOOTH))[0]} uniform-Laplacian step of {st.get('smooth', list(R.SMOOTH))[1]:g} "
             "first). Both settings are the ones the ICT bundle's build chose on its validation frames, fixed here. "
             "Error: mean ± std per-vertex mm (as Table 1, pooled over the folds). Landmark residual: "
             "|decoded - requested| at the 68 landmark vertices, max / mean mm. Roughness ratio: mean |L d| / mean |d| "
             "of the decoded field over the truth's, on the truth's moving vertices, the truth taken without the "
             "synthesiser's 0.05 mm vertex noise (same frames).\n"]
    for rig in [r for r in ref if r != "settings"]:
        for proto, methods in ref[rig].items():
            name = PROTOCOLS.get(proto) or EXTRAS.get(proto) or proto
            secs = ", ".join(f"{m} {v} s" for m, v in methods.get("_seconds", {}).items())
            lines += [f"**rig `{rig}`, {name}** ({len(methods.get('_splits', []))} split(s); fit + test time: "
                      f"{secs or '-'})\n",
                      "| method | variant | error mm | change vs as trained | landmark residual max / mean mm | "
                      "roughness ratio |", "|---|---|---|---|---|---|"]
            for method, vs in methods.items():
                if method.startswith("_"):
                    continue
                base = vs[R.BEFORE]["mean_mm"]
                for variant, r in vs.items():
                    change = "" if variant == R.BEFORE else \
                        f"{r['mean_mm'] - base:+.4f} ({100 * (r['mean_mm'] - base) / max(base, 1e-12):+.1f} %)"
                    lines.append(f"| {method} | {variant} | {r['mean_mm']:.4f} ± {r['std_mm']:.3f} | {change} | "
                                 f"{r['landmark_residual_max_mm']:.3f} / {r['landmark_residual_mean_mm']:.4f} | "
                                 f"{r['roughness_ratio']:.2f} |")
            lines.append("")
    lines.append(REFINE_MARK[1])
    return "\n".join(lines) + "\n"


def write_refinements(state: dict, settings, out: str | Path) -> dict:
    """Merge this run's refinements into ``<out>/results/s2d.json`` and ``<out>/s2d.md``; returns them."""
    out = Path(out)
    jpath, mpath = out / "results" / "s2d.json", out / "s2d.md"
    doc = json.loads(jpath.read_text()) if jpath.is_file() else {}
    doc["refinements"] = refinements(state, settings, doc.get("refinements"))
    _write(jpath, json.dumps(doc, indent=1) + "\n")
    _write(mpath, splice(mpath.read_text() if mpath.is_file() else "", section(doc["refinements"]), REFINE_MARK))
    return doc["refinements"]
