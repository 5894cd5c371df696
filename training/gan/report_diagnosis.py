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


_SHORT = {"diversity_ratio": "div", "specificity_ratio": "spec", "classification_mean": "class",
          "composed_ratio_3": "c3", "composed_ratio_10": "c10"}


def met(g: dict) -> list[str]:
    """The goals of :data:`GOALS` that the numbers ``g`` meet (short names)."""
    return [_SHORT[k] for k, (op, v) in GOALS.items() if k in g and (g[k] >= v if op == ">=" else g[k] <= v)]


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
    out.append("")
    for rig, r in rows:
        g, m = r["goals"], r["paths"]["onnx_runtime"]
        real, rep, gen = r["specificity_real_curve"], r["specificity_training_replay_curve"], m["curves"]["specificity"]
        pairs = len(r.get("specificity_real_curve") or []) and 156  # 13 labels: 156 ordered pairs
        out += [f"* **{rig}**: a generator that plays the training transitions back scores `specificity_ratio` "
                f"{_f(g['specificity_training_replay_ratio'])}, above the 1.2 goal: its candidates are the ~"
                f"{r['test_transitions'] / pairs:.1f} held-out transitions of a pair, the real spread's ~"
                f"{(r['train_transitions'] + r['test_transitions']) / pairs - 1:.1f} other real ones. At frame 0 the real "
                f"spread is {_f(real[0])} mm; every generated sample starts on the prototype, {_f(r['specificity_frame0_floor_mm'])} mm "
                f"from the nearest held-out start (the floor), and scores {_f(gen[0])} mm there (the replay "
                f"{_f(rep[0])} mm: the prototype, a mean, lies nearer the held-out starts than one subject's apex). The gap opens towards the end: at "
                f"the last frame generated {_f(gen[-1])} mm, replay {_f(rep[-1])} mm, real {_f(real[-1])} mm. Like for like, "
                f"the generator sits {_f(g['specificity_ratio_vs_training_replay'])}x the replay "
                "(`specificity_ratio_vs_training_replay`). Evaluated by "
                f"`{r.get('evaluate_command')}`: {_f(r['eval_wall_s'], 0)} s for both generator paths (shared machine).", ""]
    return out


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
           "transitions 2-10, `composed_to_alone_10_last_to_second` composed / alone of the last transition over the "
           "second's (both start on a generated end, the label pairs divided out: what accumulates beyond one "
           f"transition's miss). Numbers: `{name}`.", "",
           "| rig | composed mm by transition | alone mm by transition | composed / alone | `composed_ratio_10` | "
           "alone last/first | last3/first3 | `composed_slope_10` | `composed_ratio_10_vs_alone` | "
           "`composed_to_alone_slope_10` | `composed_to_alone_10_last_to_second` |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    for rig, r in rows:
        g, m = r["goals"], r["paths"]["onnx_runtime"]
        c, a = m["composed_long_error_by_transition_mm"], m["composed_long_alone_error_by_transition_mm"]
        out.append(f"| {rig} | {', '.join(_f(x) for x in c)} | {', '.join(_f(x) for x in a)} | "
                   f"{', '.join(_f(x / y) for x, y in zip(c, a))} | {_f(g['composed_ratio_10'])} | "
                   f"{_f(a[-1] / a[0])} | {_f(g['composed_ratio_10_last3_to_first3'])} | "
                   f"{_f(g['composed_slope_10'], 3)} | {_f(g['composed_ratio_10_vs_alone'])} | "
                   f"{_f(g['composed_to_alone_slope_10'], 3)} | {_f(g.get('composed_to_alone_10_last_to_second'))} |")
    out.append("")
    for rig, r in rows:
        g, m = r["goals"], r["paths"]["onnx_runtime"]
        c, a = m["composed_long_error_by_transition_mm"], m["composed_long_alone_error_by_transition_mm"]
        out += [f"* **{rig}**: `composed_ratio_10` {_f(g['composed_ratio_10'])} = the label pairs' own last/first "
                f"{_f(a[-1] / a[0])} (alone) x the last transition's composed / alone {_f(c[-1] / a[-1])} (it starts on a "
                "generated end, the first on the ground truth). Composed / alone of the last transition over the second's, "
                f"both on generated ends: {_f(g['composed_to_alone_10_last_to_second'])}; its slope over transitions 2-10 "
                f"{_f(100 * g['composed_to_alone_slope_10'], 1)} % of the mean per transition. The 7th transition's spike "
                f"is the label pairs': alone it is {_f(a[6])} mm against a median {_f(float(np.median(a)))} mm.", ""]
    out += ["With the apex anchor a transition depends on the noise of the previous transition and its own only "
            "(`tests/test_gan_baselines.py::test_apex_anchor_forgets_all_but_the_previous_transition`): an offset "
            "cannot accumulate, the error of a later transition is its label pair's plus one generated end's miss. "
            "The 7th transitions of the five 10-transition sequences are bareteeth -> neutral, lips_up -> mouth_down, "
            "mouth_open -> mouth_extreme, lips_back -> high_smile and mouth_open -> high_smile (`evaldata.sequences`, "
            "seed 0).", ""]
    for _rig, r in rows:
        out += [f"![{img.split('/')[-1]}]({img.removeprefix('docs/')})" for img in r.get("images", []) if "composed" in img]
    return out + [""]


_SWEEP_KEYS = ("diversity_ratio", "specificity_ratio", "specificity_ratio_vs_training_replay", "classification_mean",
               "composed_ratio_3", "composed_ratio_10", "composed_ratio_10_vs_alone")


def sweep_section(sweeps: dict[str, dict]) -> list[str]:
    """The v3 one-change runs per rig (``python -m training.gan.sweep --anchor-apex --ladder ...``)."""
    if not sweeps:
        return []
    out = ["## Closer to all goals at once: the one-change runs (`python -m training.gan.sweep`, v3 and v4)", ""]
    for path, s in sorted(sweeps.items()):
        out += [f"**{s['rig']}** (`{path}`, written by `{s.get('command', 'python -m training.gan.sweep')}`): every run fine-tunes `{s['base']}` (`base`"
                f"{', the paper' + chr(39) + 's loss' if '/gan/' in s['base'] else ''}) with one "
                f"setting changed, scored after each of {s.get('ladder', [s['iters']])} iterations (one run, resumed); "
                f"torch path, {s['samples']} samples per pair, a 20-tree classifier (accuracies read lower than the "
                "200-tree evaluation), composed with the runtime's apex anchor; rows without a change are checkpoints "
                "scored as they are (`base`, and the references given with `--reference`). The training replay "
                "(a perfect generator) scores `specificity_ratio` "
                f"{_f(s['runs']['base'].get('specificity_training_replay_ratio'))} on this rig. Sweep wall time "
                f"{_f(s.get('wall_s'), 0)} s (shared machine).", "",
                "| run | changed | iterations | " + " | ".join(f"`{k}`" for k in _SWEEP_KEYS) + " | goals met | train wall s |",
                "|---|---|---|" + "---|" * len(_SWEEP_KEYS) + "---|---|"]
        for name, r in s["runs"].items():
            what = r["changed"] or (f"checkpoint `{r['checkpoint']}`" if r.get("checkpoint") else "-")
            out.append(f"| {name} | {what} | {r.get('iterations', '-')} | "
                       + " | ".join(_f(r.get(k), 3) for k in _SWEEP_KEYS) + f" | {', '.join(met(r)) or '-'} | "
                       f"{_f(r['train_wall_s'], 0)} |")
        out.append("")
    out += _SWEEP_READING.splitlines() + [""]
    if any("_v4_" in path for path in sweeps):
        out += _SWEEP_V4_READING.splitlines() + [""]
    return out + _later_reading(sweeps)


def _row(sweeps: dict, version: str, rig: str, run: str) -> dict | None:
    s = sweeps.get(f"docs/results/gan_sweep_{version}_{rig}.json")
    return None if s is None else s["runs"].get(run)


def _later_reading(sweeps: dict) -> list[str]:
    """What the v5-v8 runs changed, against the v3 runs they vary (numbers from the sweep files)."""
    out = []
    pick = lambda r: f"{_f(r['diversity_ratio'])} / {_f(r['classification_mean'])}"  # noqa: E731
    for rig in ("ours", "ict"):
        ref = _row(sweeps, "v3", rig, "nearest8@300")
        rows = [(name, _row(sweeps, v, rig, f"{name}@300")) for v, name in
                (("v4", "nearest8_cls1"), ("v5", "nearest8_amp"), ("v6", "nearest8_end"), ("v6", "nearest8_end_amp"))]
        rows = [(n, r) for n, r in rows if r]
        if ref and rows:
            out.append(f"* **{rig}**, diversity / accuracy after 300 iterations from the shipped generator (20-tree "
                       f"classifier): `nearest8` {pick(ref)}; " + "; ".join(f"`{n}` {pick(r)}" for n, r in rows) + ".")
        v2 = _row(sweeps, "v3", rig, "v2")
        slow = [(k, r) for k, r in (sweeps.get(f"docs/results/gan_sweep_v7_{rig}.json") or {"runs": {}})["runs"].items()
                if k.startswith("nearest8_slow@")]
        anneal = [(k, r) for k, r in (sweeps.get(f"docs/results/gan_sweep_v8_{rig}.json") or {"runs": {}})["runs"].items()
                  if k.startswith("nearest8_anneal@")]
        if v2 and (slow or anneal):
            out.append(f"* **{rig}**, from the v2 generator ({pick(v2)}): " + "; ".join(
                f"`{k}` {pick(r)}" for k, r in slow + anneal) + " (v7: lr 1e-4; v8: then lr 2e-5).")
        v9 = [(k, r) for f, sw in sorted(sweeps.items()) if f.startswith("docs/results/gan_sweep_v9_")
              and f.endswith(f"_{rig}.json") for k, r in sw["runs"].items()]
        if v9:
            base = next((r for k, r in v9 if k == "base"), None)
            runs = [(k, r) for k, r in v9 if k != "base"]
            out.append(f"* **{rig}**, 1,000 more iterations from the v8 generator{f' ({pick(base)})' if base else ''}: "
                       + "; ".join(f"`{k}` {pick(r)}" for k, r in runs)
                       + " (v9: the same loss again, and the L1 to the nearest of 4 samples; lr 2e-5): the plateau.")
    if not out:
        return []
    return ["v5 (`--amp-from-motion`), v6 (`--critic-sees-end`): misread samples are mostly the right start and a "
            "neighbouring end, and their ends miss the end label's apex by about twice what correctly read samples "
            "do; much of that miss is the amplitude (a transition's end is its start plus the amplitude times the "
            "unit motion's integral), so the amplitude head was given the motion's features (v5) and the critic the "
            "end move itself (v6). Neither moves a run off the trade-off. A lower learning rate after the diverse "
            "fine-tune (v7: the same loss at lr 1e-4, v8: then 2e-5) gives up some of v2's diversity for accuracy, "
            "and lands a few points of accuracy above the 300-iteration runs of the same diversity: a small step "
            "off the trade-off, then a plateau (500 and 1,000 iterations read the same):", ""] + out + [""]


_SWEEP_READING = """\
Reading: every run lies on one trade-off. What raises `diversity_ratio` lowers `classification_mean` and
raises `specificity_ratio` (and `composed_ratio_10`: the later transitions start on more diverse ends); the
number of nearest samples m (`rec_samples`) sets where on it a run lands, within 150 iterations (300
add a little diversity), and doubling the L1 weight at m = 8 (`nearest8_rec20`) moves back along it (less
diversity, better accuracy and composed ratios) rather than off it. Against the training-replay baseline the
generators sit 1.04-1.35x (`specificity_ratio_vs_training_replay`); `specificity_ratio` <= 1.2 is below what
replaying the training transitions scores (1.37 ours, 1.39 ict): a generator that reproduced the training
distribution exactly would miss it, only samples that sit nearer the held-out transitions than the training
transitions do (collapsed towards each pair's centre, the opposite of the diversity goal) could meet it.
On ours `nearest8_rec20@300` is the one run that meets diversity and both composed goals at once (three of
five at this sample count, the shipped and v2 generators two each). On ict the runs with diversity >= 0.7 (v2,
`nearest8`) read `composed_ratio_10` 1.09-1.12 here (v2 1.107 in the full evaluation) and all lose accuracy
against the shipped generator, whose 200-tree accuracy meets 95 %: no ict run beats both."""


_SWEEP_V4_READING = """\
v4 (`alpha_cls`, `training/gan/aux_classifier.py`): an auxiliary label classifier (the critic's body, trained on
the real training motions and frozen, AC-GAN style) whose cross-entropy the generator also minimises. It
changes nothing: the classifier already reads the generated samples as their pair (its cross-entropy is
0.002-0.009 in every run's log), while the evaluation's random forest misreads 20-30 % of them, so the term
has no gradient to give. Accuracy and diversity land where `nearest8` alone lands, on the same trade-off."""


def ceilings_section(ceil: dict, name: str) -> list[str]:
    """What a perfect generator can score, and what truncation / end clipping trade (``training.gan.ceilings``)."""
    rigs = ceil.get("rigs", {})
    if not rigs:
        return []
    out = ["## What limits diversity and accuracy together (`python -m training.gan.ceilings`)", "",
           f"Numbers: `{name}`, written by `{ceil['command']}` (200-tree classifier, the evaluation's pairs). "
           "**Perfect generator**: the real transitions replayed as the runtime plays a generated motion, from the "
           "start label's prototype; `beta` is the share of each subject's start offset that stays at the end "
           "(1: the runtime's convention, a move `x_T - x_0` played from the prototype; 0: each subject's own end "
           "apex kept).", "",
           "| rig | beta | classification (goal >= 0.95) | diversity_ratio (goal >= 0.7) |", "|---|---|---|---|"]
    for rig, r in rigs.items():
        for beta, v in r["perfect_generator_beta"].items():
            out.append(f"| {rig} | {beta} | {_f(v['classification'], 3)} | {_f(v['diversity_ratio'], 3)} |")
    out.append("")
    out += composed_ceiling_lines(rigs)
    gens = [(rig, r["generator"]) for rig, r in rigs.items() if "generator" in r]
    if gens:
        out += ["**A trained generator, traded**: its noise scaled by `psi` (truncation), or each transition's end "
                "pulled into the `q`-quantile ball of the real ends of its end label (end clipping).", "",
                "| rig | checkpoint | change | classification | diversity_ratio |", "|---|---|---|---|---|"]
        for rig, g in gens:
            for key, label in (("truncation_psi", "psi"), ("end_clip_quantile", "q")):
                for x, v in g[key].items():
                    out.append(f"| {rig} | `{g['checkpoint']}` | {label} = {x} | {_f(v['classification'], 3)} | "
                               f"{_f(v['diversity_ratio'], 3)} |")
        out.append("")
    out += _CEILINGS_READING.splitlines() + [""]
    for rig, g in gens:
        ok = [(float(x), v) for x, v in g["truncation_psi"].items() if v["classification"] >= 0.95]
        if ok:
            psi, v = max(ok, key=lambda t: t[0])
            out.append(f"* **{rig}**: the largest `psi` that reads 95 % is {psi:g}, at `diversity_ratio` "
                       f"{_f(v['diversity_ratio'], 3)}.")
        else:
            out.append(f"* **{rig}**: no `psi` measured reads 95 % (at most {_f(max(v['classification'] for v in g['truncation_psi'].values()), 3)}).")
    return out + [""]


def composed_ceiling_lines(rigs: dict) -> list[str]:
    """The drift goal scored on the perfect generator (real training motions composed by the runtime)."""
    rows = [(rig, r["perfect_generator_composed"]) for rig, r in rigs.items() if r.get("perfect_generator_composed")]
    if not rows:
        return []
    out = ["**Perfect generator, composed**: real training motions of each pair (`ceilings.replay_generator`) "
           "composed by the runtime into the evaluation's sequences of the held-out subjects and scored as the "
           "drift goal scores a generator: error of the last transition over the first (goal <= 1.1), and the "
           "same transitions each played alone from their ground-truth start (`composed / alone`: 1 for the "
           "first transition by construction).", "",
           "| rig | composed_ratio_3 | composed_ratio_10 | error by transition, 10 (mm) | composed / alone, 10 |",
           "|---|---|---|---|---|"]
    for rig, c in rows:
        d10 = c.get("drift_10", {})
        out.append(f"| {rig} | {_f(c.get('composed_ratio_3'), 3)} | {_f(c.get('composed_ratio_10'), 3)} | "
                   + ", ".join(_f(x, 2) for x in c.get("composed_error_by_transition_10_mm", [])) + " | "
                   + ", ".join(_f(x, 2) for x in d10.get("composed_to_alone", [])) + " |")
    return out + ["", _COMPOSED_READING, ""]


_COMPOSED_READING = """\
Reading: the drift goal compares two different label pairs, and the first transition is the only one that
starts on the subject's true frame (neutral); every later one starts on an end that carries no subject's own
apex. A generator that reproduced the training motions exactly pays that once, at the second transition
(`composed / alone` jumps there and then stays level: no divergence), and its `composed_ratio_10` is what the
last pair's difficulty and that one-off step make it. Where this ceiling is above 1.1, no generator meets the
goal as defined on these sequences; the label-matched reading is `composed / alone` from the second transition on."""


_CEILINGS_READING = """\
Reading: under the runtime's convention (`beta` 1) a generator that reproduced the real moves exactly would
score just above the accuracy goal on ours and comfortably on ict, with diversity well above 0.7: both goals
can be met together, but on ours with almost no margin. Keeping each subject's own end apex (`beta` 0) would
lift the accuracy ceiling and drop the diversity ceiling below 0.7 on both rigs: part of the real diversity is
the spread of the subjects' starts, which no generator that starts on the prototype has. The trained generators
sit well inside these ceilings: truncation and end clipping only move them along the trade-off (every step that
gains accuracy loses diversity), so the gap is the generator's fidelity, not the composition or the sampling."""


def goals_section(detail: dict, name: str, title: str) -> list[str]:
    """The goal numbers of an evaluated generator (e.g. a candidate), runtime path, with met / missed."""
    rows = _rigs(detail)
    if not rows:
        return []
    out = [f"### {title}", "", f"Numbers: `{name}` (full evaluation, 64 samples per pair, 200-tree classifier, "
           "the same evaluation as the two tables above: the current recipe's generators in `docs/results/gan.json`, "
           "the paper-loss ones in `docs/results/gan_before.json`, the v2 ones in `docs/results/gan_diagnosis.json`). A sweep run's checkpoint is copied to `<runs>/<rig>/final.pt` "
           "and evaluated with `python -m training.gan.evaluate --rigs <rig> --runs <runs> --json "
           f"{name} --md <elsewhere> --img-dir docs/img/gan_candidate`; the sweep trains with `--seed 1`, so the "
           "run is `python -m training.gan.train --transitions <cache>/gan/<rig>/train.npz --out DIR --batch 64 "
           "--lr 5e-4 --seed 1 --init <cache>/gan/<rig>/final.pt` plus its change and `--iters`.", "",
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
    out.append("")
    for _rig, r in rows:
        out += [f"![{img.split('/')[-1]}]({img.removeprefix('docs/')})" for img in r.get("images", [])]
    return out + [""]
