"""The S2D-Dec evaluation's outputs: ``docs/results/s2d.json``, the figures and ``docs/s2d.md``.

:func:`write_outputs` saves this run's rig states (:mod:`.eval_state`), merges the other rigs', and writes
the JSON, the figures (:mod:`.report_figures`) and the markdown (:mod:`.report_md`). The section
``benchmarks.decoder_quality`` measured (``decoder_quality`` in the JSON, the marked block of the markdown) and the
refinements (``refinements``, :mod:`.refine_report`) are kept.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from facemotion_runtime._atomic import atomic_path

from .eval_state import merged_state, save_rig_states
from .report_figures import cumulative_plot, heatmap_figure
from .report_md import MARKS, PROTOCOLS, marked_block, render_markdown, splice

KEPT_KEYS = ("decoder_quality", "refinements")


def _atomic_write(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_outputs(state: dict, settings, out: str | os.PathLike, figures: bool = True) -> None:
    """Save this run's rig states, merge the other rigs', write the JSON, figures and markdown."""
    out = Path(out)
    save_rig_states(state)
    st = merged_state(state)
    rigs = [r for r in ("ours", "ict") if r in st["results"]] + \
        [r for r in st["results"] if r not in ("ours", "ict")]
    kept = {}  # sections other scripts measured (benchmarks.decoder_quality) survive a rerun
    if (out / "results" / "s2d.json").is_file():
        kept = {k: v for k, v in json.loads((out / "results" / "s2d.json").read_text()).items() if k in KEPT_KEYS}
    _atomic_write(out / "results" / "s2d.json",
                  json.dumps({**{r: st["results"][r] for r in rigs}, **kept}, indent=1, sort_keys=False) + "\n")
    made: dict[str, dict[str, str]] = {}
    for rig in rigs:
        stats = st["stats"].get(rig) or {}
        panels = {PROTOCOLS[p]: stats[p] for p in PROTOCOLS if stats.get(p)}
        made[rig] = {}
        if figures and rig in state["results"] and panels:
            path = out / "img" / f"s2d_cumulative_{rig}.png"
            cumulative_plot(panels, path, title=f"Cumulative per-vertex error, rig '{rig}'")
        mesh = (st["mesh"] or {}).get(rig)
        if figures and rig in state["results"] and stats.get("expression") and mesh is not None:
            errs = {m: s.vertex_mean() for m, s in stats["expression"].items()}
            path = out / "img" / f"s2d_heatmap_{rig}.png"
            heatmap_figure(mesh[0], mesh[1], errs, path,
                           title=f"Mean per-vertex error, expression protocol, rig '{rig}' (mm)")
        for kind in ("cumulative", "heatmap"):
            if (out / "img" / f"s2d_{kind}_{rig}.png").is_file():
                made[rig][kind] = f"s2d_{kind}_{rig}.png"
    text = render_markdown(st, rigs, made, settings)
    old = (out / "s2d.md").read_text() if (out / "s2d.md").is_file() else ""
    for mark in MARKS:
        block = marked_block(old, mark)
        if block is not None:
            text = splice(text, block, mark)
    _atomic_write(out / "s2d.md", text)
