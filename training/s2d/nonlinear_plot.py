"""The error-vs-epochs plot of :mod:`training.s2d.nonlinear` (``docs/img/s2d_nonlinear_epochs.png``).

Left: the mean per-vertex error over the face; right: over the corrective shape's vertices (where the data
is non-linear in the landmarks). Per data variant (one colour): the held-out error of every finished S2D-Dec
run at its epoch count (markers; each run its own cosine schedule), the validation curve of each run
(``val_mm`` per epoch, thin lines; left panel only, it is over all vertices) and the linear map's error
(dashed). Log scale; errors under :data:`FLOOR` mm are drawn at the floor.
"""

from __future__ import annotations

from pathlib import Path

FLOOR = 1e-4


def _runs(entry: dict) -> list[tuple[int, dict]]:
    out = [(int(k[4:].split("ep")[0]), v) for k, v in entry.items() if k.startswith("s2d_") and isinstance(v, dict)]
    return sorted(out, key=lambda x: x[0])


def plot_epochs(res: dict, path: Path) -> Path:
    """Draw the plot of the nonlinear results ``res`` to ``path`` (PNG, written via a temporary file)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from facemotion_runtime._atomic import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (name, e) in enumerate(res["results"].items()):
        runs = _runs(e)
        if not runs:
            continue
        c = colours[i % len(colours)]
        for ax, key in zip(axes, ("mm", "cheek_mm")):
            xs = [ep for ep, r in runs if "epochs_run" not in r]
            ys = [max(r[key], FLOOR) for ep, r in runs if "epochs_run" not in r]
            ax.plot(xs, ys, "o-", color=c, lw=1.8, label=f"{name}: S2D-Dec, held-out")
            lin = max(e["linear_map"][key], FLOOR)
            ax.axhline(lin, color=c, ls="--", lw=1.2, label=f"{name}: linear map ({e['linear_map'][key]:.4f} mm)")
        for _, r in runs:
            curve = r.get("val_curve") or []
            if curve:
                axes[0].plot([a for a, _ in curve], [max(b, FLOOR) for _, b in curve], color=c, lw=0.7, alpha=0.5)
    axes[0].set_title("all vertices (thin: validation curve of each run)")
    axes[1].set_title("corrective shape's vertices (non-linear in the landmarks)")
    ticks = sorted({ep for e in res["results"].values() for ep, _ in _runs(e)} | {1})
    for ax in axes:
        ax.set_yscale("log")
        ax.set_xscale("log")
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set_xlabel("S2D-Dec training epochs (each run: cosine decay over its epochs)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel(f"mean per-vertex error (mm; < {FLOOR:g} drawn at {FLOOR:g})")
    axes[1].legend(fontsize=7, loc="center right")
    fig.suptitle("S2D-Dec vs the linear map of the landmarks with training length (rig 'ours', one subject)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path
