"""Figures and the markdown report of the S2D-Dec evaluation (``docs/s2d.md``).

* :func:`cumulative_plot`: Fig. 4, fraction of vertex errors below a threshold (mm), one curve per
  method, one panel per protocol.
* :func:`heatmap_figure`: Fig. 5, mean per-vertex error (mm) of each method rendered on a neutral with
  the preview renderer, a shared colour scale.
* :func:`markdown_table`: a methods x protocols table of ``mean ± std`` mm.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from facemotion_runtime._atomic import atomic_path

from .metrics import ErrorStats


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def cumulative_plot(panels: dict[str, dict[str, ErrorStats]], path: str | os.PathLike, title: str = "",
                    xmax: float | None = None) -> Path:
    """``panels``: {protocol: {method: stats}} -> one PNG with a cumulative-error panel per protocol."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False, dpi=90)
    for ax, (proto, methods) in zip(axes[0], panels.items()):
        top = xmax
        if top is None:  # the 99th percentile of the worst method, so the curves fill the panel
            top = max(float(np.interp(0.99, *reversed(st.cumulative()))) for st in methods.values())
            top = max(top, 0.5)
        for name, st in methods.items():
            x, y = st.cumulative()
            keep = x <= top * 1.05
            ax.plot(np.r_[0, x[keep]], np.r_[0, 100 * y[keep]], label=f"{name} ({st.mean:.2f})", lw=1.6)
        ax.set_xlim(0, top)
        ax.set_ylim(0, 100)
        ax.set_xlabel("per-vertex error (mm)")
        ax.set_ylabel("% of vertices")
        ax.set_title(proto)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def heatmap_figure(neutral: np.ndarray, faces: np.ndarray, errors: dict[str, np.ndarray],
                   path: str | os.PathLike, title: str = "", size: int = 260, vmax: float | None = None) -> Path:
    """Render each method's per-vertex mean error (N,) on ``neutral``; a shared colour bar in mm."""
    from facemotion_runtime.preview import render

    plt = _plt()
    vmax = vmax or max(float(np.percentile(e, 99)) for e in errors.values())
    fig, axes = plt.subplots(1, len(errors), figsize=(2.4 * len(errors) + 0.6, 2.9), squeeze=False, dpi=90)
    for ax, (name, e) in zip(axes[0], errors.items()):
        img = render(neutral, faces, size=(size, size), colors=np.asarray(e, np.float64), cmap="jet",
                     vmin=0.0, vmax=vmax)
        ax.imshow(img)
        ax.set_title(f"{name}\nmean {float(np.mean(e)):.2f} mm", fontsize=8)
        ax.axis("off")
    sm = plt.cm.ScalarMappable(cmap="jet", norm=plt.Normalize(0, vmax))
    fig.colorbar(sm, ax=axes[0].tolist(), fraction=0.025, pad=0.02, label="mm")
    if title:
        fig.suptitle(title, fontsize=9)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def fmt(summary: dict | None) -> str:
    if not summary:
        return "-"
    return f"{summary['mean_mm']:.3f} ± {summary['std_mm']:.3f}"


def markdown_table(table: dict[str, dict[str, dict]], protocols: list[str], headers: list[str] | None = None,
                   bold_best: bool = True) -> str:
    """``table``: {protocol: {method: summary}} -> rows = methods, columns = protocols."""
    methods = list(dict.fromkeys(m for p in protocols for m in table.get(p, {})))
    best = {p: min(table[p], key=lambda m: table[p][m]["mean_mm"]) for p in protocols if table.get(p)}
    lines = ["| method | " + " | ".join(headers or protocols) + " |",
             "|---|" + "---|" * len(protocols)]
    for m in methods:
        cells = []
        for p in protocols:
            s = fmt(table.get(p, {}).get(m))
            cells.append(f"**{s}**" if bold_best and best.get(p) == m and s != "-" else s)
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


PAPER = {"S2D-Dec": 0.52, "PCA-220": 0.76, "DL-3DMM": 0.86, "Neural3DMM": 0.75}  # CoMA expression split, mm
PROTOCOLS = {"expression": "expression 4-fold (coma-like)", "identity": "identity 4-fold (coma-like)",
             "expression_holdout": "2-expression hold-out (emotions)",
             "identity_holdout": "10-identity hold-out (emotions)"}
EXTRAS = {"cross": "coma-like -> emotions", "cross_reverse": "emotions -> coma-like"}


def _fingerprint(settings: dict) -> str:
    import hashlib
    import json

    keep = {k: v for k, v in settings.items() if k not in ("rigs", "command", "max_folds", "extras_rig", "notes")}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, default=str).encode()).hexdigest()[:12]


def state_dir() -> Path:
    from .methods import cache_root

    return cache_root() / "s2d_eval"


def save_rig_states(state: dict) -> None:
    """Pickle each rig's results to the cache, so per-rig runs (in parallel processes) merge."""
    import pickle

    fp = _fingerprint(state["settings"])
    for rig in state["results"]:
        part = {k: {rig: state[k].get(rig)} for k in ("results", "stats", "info", "mesh")}
        part["settings"], part["fingerprint"] = state["settings"], fp
        path = state_dir() / f"state_{rig}.pkl"
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            pickle.dump(part, f)


def merged_state(state: dict, rigs: tuple[str, ...] = ("ours", "ict")) -> dict:
    """``state`` plus the cached results of other rigs run with the same settings."""
    import pickle

    fp = _fingerprint(state["settings"])
    out = {k: dict(state.get(k, {})) for k in ("results", "stats", "info", "mesh")}
    out["settings"], out["commands"] = state["settings"], {}
    for rig in rigs:
        path = state_dir() / f"state_{rig}.pkl"
        if rig in out["results"] or not path.is_file():
            continue
        with open(path, "rb") as f:
            part = pickle.load(f)
        if _fingerprint(part["settings"]) != fp:
            continue
        for k in ("results", "stats", "info", "mesh"):
            out[k][rig] = part[k][rig]
        out["commands"][rig] = part["settings"].get("command", "")
    return out


def _atomic_write(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_outputs(state: dict, settings, out: str | os.PathLike, figures: bool = True) -> None:
    """Save this run's rig states, merge the other rigs', write the JSON, figures and markdown."""
    import json

    from .report_md import render_markdown

    out = Path(out)
    save_rig_states(state)
    st = merged_state(state)
    rigs = [r for r in ("ours", "ict") if r in st["results"]] + \
        [r for r in st["results"] if r not in ("ours", "ict")]
    _atomic_write(out / "results" / "s2d.json",
                  json.dumps({r: st["results"][r] for r in rigs}, indent=1, sort_keys=False) + "\n")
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
    _atomic_write(out / "s2d.md", render_markdown(st, rigs, made, settings))
