"""Figures of the S2D-Dec evaluation (``docs/img/s2d_*.png``).

* :func:`cumulative_plot`: Fig. 4, fraction of vertex errors below a threshold (mm), one curve per
  method, one panel per protocol.
* :func:`heatmap_figure`: Fig. 5, mean per-vertex error (mm) of each method rendered on a neutral with
  the preview renderer, a shared colour scale.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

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
