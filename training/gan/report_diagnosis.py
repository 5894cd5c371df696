"""The diagnosis sections of docs/gan.md: specificity baselines, drift statistics, the v3 sweep, a candidate.

Each section renders from JSON written by the scripts that measured it: the evaluation's detail records
(``docs/results/gan_diagnosis_detail.json``, ``docs/results/gan_candidate_detail.json``, from
``python -m training.gan.evaluate --json ...``) and the sweeps (``docs/results/gan_sweep_v3_<rig>.json``,
``python -m training.gan.sweep``).
"""

from __future__ import annotations

import numpy as np

GOALS = {"diversity_ratio": (">=", 0.7), "specificity_ratio": ("<=", 1.2), "classification_mean": (">=", 0.95),
         "composed_ratio_3": ("<=", 1.1), "composed_ratio_10": ("<=", 1.1)}  # issue 14


def _f(x, nd=2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{nd}f}"


def _rigs(detail: dict) -> list[tuple[str, dict]]:
    return [(rig, r) for rig, r in detail.items() if isinstance(r, dict) and "paths" in r]


def baselines_section(detail: dict, name: str) -> list[str]:
    """Specificity against what real data and a perfect (training-replaying) generator score."""
    rows = [(rig, r) for rig, r in _rigs(detail) if r.get("specificity_training_replay_curve")]
    if not rows:
        return []
    out = ["### Is the specificity baseline like-for-like? (issue 14, diagnosis)", "",
           "`specificity_ratio` divides the generated samples' distance to the nearest of the pair's ~3 held-out "
           "transitions by the *real spread*: each held-out transition against the nearest of all other real "
           "transitions of the pair (training and held-out, several times more candidates). The *training replay* "
           "scores each training transition of the pair exactly as a generated sample is scored (nearest held-out, "
           "same frames and units, `training.gan.baselines`): what a perfect generator that plays the training "
           "transitions back gets. The *frame-0 floor* is the distance of the start every generated sample has "
           "(the start label's prototype on the reference face) to the nearest held-out start of the pair. "
           f"Numbers: `{name}` (keys `specificity_training_replay_mm`, `specificity_training_replay_ratio`, "
           "`specificity_ratio_vs_training_replay`, `specificity_frame0_floor_mm`).", "",
           "| rig | generator | real spread mm | training replay mm | replay / real spread (a perfect generator's "
           "`specificity_ratio`) | generated mm | `specificity_ratio` | generated / replay | frame 0: real / replay / "
           "generated / floor mm |", "|---|---|---|---|---|---|---|---|---|"]
    for rig, r in rows:
        g, m = r["goals"], r["paths"]["onnx_runtime"]
        real, rep, gen = r["specificity_real_curve"], r["specificity_training_replay_curve"], m["curves"]["specificity"]
        out.append(f"| {rig} | `{r.get('checkpoint')}` | {_f(r['specificity_real_mm'])} | "
                   f"{_f(r['specificity_training_replay_mm'])} | {_f(g['specificity_training_replay_ratio'])} | "
                   f"{_f(m['specificity_mean_mm'])} | {_f(g['specificity_ratio'])} | "
                   f"{_f(g['specificity_ratio_vs_training_replay'])} | {_f(real[0])} / {_f(rep[0])} / {_f(gen[0])} / "
                   f"{_f(r['specificity_frame0_floor_mm'])} |")
    return out + [""]


def drift_section(detail: dict, name: str) -> list[str]:
    """Composed error per transition over 10 transitions, alone vs composed, and the trend statistics."""
    rows = [(rig, r) for rig, r in _rigs(detail)
            if "composed_long_alone_error_by_transition_mm" in r["paths"]["onnx_runtime"]]
    if not rows:
        return []
    out = ["### Drift over 10 transitions: label pairs or accumulation? (issue 14, goal 2)", "",
           "Each transition of the 10-transition sequences is also played *alone* from its ground-truth start "
           "(same subject, pair and noise, apex anchor on; `training.gan.drift`). Its error is the label pair's "
           "own difficulty; composed / alone divides it out (1 at the first transition, where both start on the "
           "ground truth). `composed_ratio_10_vs_alone` is the last transition's composed / alone over the "
           "first's; `composed_slope_10` the least-squares slope of the composed error against the transition "
           "index as a fraction of its mean, `composed_to_alone_slope_10` the same for composed / alone over "
           f"transitions 2-10. Numbers: `{name}`.", "",
           "| rig | composed mm by transition | alone mm by transition | composed / alone | `composed_ratio_10` | "
           "alone last/first | last3/first3 | `composed_slope_10` | `composed_ratio_10_vs_alone` | "
           "`composed_to_alone_slope_10` |", "|---|---|---|---|---|---|---|---|---|---|"]
    for rig, r in rows:
        g, m = r["goals"], r["paths"]["onnx_runtime"]
        c, a = m["composed_long_error_by_transition_mm"], m["composed_long_alone_error_by_transition_mm"]
        out.append(f"| {rig} | {', '.join(_f(x) for x in c)} | {', '.join(_f(x) for x in a)} | "
                   f"{', '.join(_f(x / y) for x, y in zip(c, a))} | {_f(g['composed_ratio_10'])} | "
                   f"{_f(a[-1] / a[0])} | {_f(g['composed_ratio_10_last3_to_first3'])} | "
                   f"{_f(g['composed_slope_10'], 3)} | {_f(g['composed_ratio_10_vs_alone'])} | "
                   f"{_f(g['composed_to_alone_slope_10'], 3)} |")
    out.append("")
    for _rig, r in rows:
        out += [f"![{img.split('/')[-1]}]({img.removeprefix('docs/')})" for img in r.get("images", []) if "composed" in img]
    return out + [""]


_SWEEP_KEYS = ("diversity_ratio", "specificity_ratio", "specificity_ratio_vs_training_replay", "classification_mean",
               "composed_ratio_3", "composed_ratio_10", "composed_ratio_10_vs_alone")


def sweep_section(sweeps: dict[str, dict]) -> list[str]:
    """The v3 one-change runs per rig (``python -m training.gan.sweep --anchor-apex --ladder ...``)."""
    if not sweeps:
        return []
    out = ["## Closer to all goals at once: the v3 one-change runs (`python -m training.gan.sweep`)", ""]
    for path, s in sorted(sweeps.items()):
        out += [f"**{s['rig']}** (`{path}`, written by `{s.get('command', 'python -m training.gan.sweep')}`): every run fine-tunes `{s['base']}` (the paper's loss, `base`) with one "
                f"setting changed, scored after each of {s.get('ladder', [s['iters']])} iterations (one run, resumed); "
                f"torch path, {s['samples']} samples per pair, a 20-tree classifier (accuracies read lower than the "
                "200-tree evaluation), composed with the runtime's apex anchor; rows without a change are checkpoints "
                "scored as they are (`base`, and the references given with `--reference`). The training replay "
                "(a perfect generator) scores `specificity_ratio` "
                f"{_f(s['runs']['base'].get('specificity_training_replay_ratio'))} on this rig. Sweep wall time "
                f"{_f(s.get('wall_s'), 0)} s (shared machine).", "",
                "| run | changed | iterations | " + " | ".join(f"`{k}`" for k in _SWEEP_KEYS) + " | train wall s |",
                "|---|---|---|" + "---|" * len(_SWEEP_KEYS) + "---|"]
        for name, r in s["runs"].items():
            what = r["changed"] or (f"checkpoint `{r['checkpoint']}`" if r.get("checkpoint") else "-")
            out.append(f"| {name} | {what} | {r.get('iterations', '-')} | "
                       + " | ".join(_f(r.get(k)) for k in _SWEEP_KEYS) + f" | {_f(r['train_wall_s'], 0)} |")
        out.append("")
    return out


def goals_section(detail: dict, name: str, title: str) -> list[str]:
    """The goal numbers of an evaluated generator (e.g. a candidate), runtime path, with met / missed."""
    rows = _rigs(detail)
    if not rows:
        return []
    out = [f"### {title}", "", f"Numbers: `{name}` (full evaluation, 64 samples per pair, 200-tree classifier).", "",
           "| rig | checkpoint | " + " | ".join(f"{k} (goal {op} {v})" for k, (op, v) in GOALS.items())
           + " | `specificity_ratio_vs_training_replay` |", "|---|---|" + "---|" * (len(GOALS) + 1)]
    for rig, r in rows:
        g = r["goals"]
        cells = [f"{g[k]:.3f} ({'met' if (g[k] >= v if op == '>=' else g[k] <= v) else 'missed'})" if k in g else "n/a"
                 for k, (op, v) in GOALS.items()]
        out.append(f"| {rig} | `{r.get('checkpoint')}` | " + " | ".join(cells)
                   + f" | {_f(g.get('specificity_ratio_vs_training_replay'), 3)} |")
        out.append(f"| | training: `{r.get('train_command')}`, {r.get('train_iterations')} iterations, "
                   f"{_f(r.get('train_cpu_wall_s'), 0)} s; evaluation {_f(r.get('eval_wall_s'), 0)} s ||||||")
    return out + [""]
