"""The markdown of ``docs/s2d.md`` from the merged evaluation state (see :mod:`training.s2d.report`)."""

from __future__ import annotations

import os

INTRO = """# S2D-Dec evaluation (paper Tables 1-4, Figs. 4-5)

Sparse-to-dense decoding: 68 landmark displacements -> dense per-vertex displacements. Every number
below is the **mean ± std of the per-vertex Euclidean error in mm** over all test frames x vertices
(pooled over the folds that ran), measured by `training/s2d/evaluate.py` on data from our synthesiser
(`training.data.synth.presets`: `coma-like` = 12 subjects x 13 CoMA-like labels, `emotions` = 50 subjects
x 7 labels), on rig `ours` (the procedural face) and/or rig `ict` (ICT-FaceKit geometry). The machine-read
numbers are in `docs/results/s2d.json` (`{rig: {protocol: {method: {mean_mm, std_mm, frames}}}}`).

"""

METHODS = """## Methods (same data, same splits)

* **S2D-Dec** - `training.s2d.train.train_s2d` (spiral decoder 204 -> 128/64/32/32/16 -> 3 on a 4-level
  quadric hierarchy, loss L_dr + 0.1 L_pr with landmark-distance weights, Adam, batch 16), trained for a
  fixed number of epochs (under Settings) with the learning rate decayed by a cosine from 1e-3 to 1e-5
  (the paper keeps 1e-3; the last row of Table 4 is the constant rate, to show what the decay brings);
  best validation epoch kept; validation = 10 % of the training subjects.
* **PCA-38 / PCA-220** - PCA of the training dense displacements (flattened N*3), k = 38 and k = 220
  (capped at frames - 1); coefficients from the landmark rows by Tikhonov-regularised least squares
  (ridge scaled by the PCA variances, closed form, lambda chosen on a 15 % take-level validation split,
  then the basis refitted on all training frames). The number of components holding 99 % of the
  variance is listed under Details (`k99`).
* **DL-3DMM** - sklearn `MiniBatchDictionaryLearning`, 220 atoms, L1-sparse codes (alpha 0.05 of the RMS
  displacement norm), learnt in the span of the top-400 principal directions (an orthonormal change of
  basis; `retained` = variance fraction held) on 85 % of the training takes; fitted to the landmarks by the
  same prior-scaled ridge (prior = mean square of the training codes), lambda on the other 15 %.
* **Neural3DMM** (modified, as in the paper) - spiral mesh encoder of the subject's neutral -> 16-d
  latent, concatenated with the 204-d landmark displacement, spiral decoder on the same hierarchy
  (`training.s2d.layers`), trained with the same weighted L_pr loss plus the auto-encoder's neutral
  reconstruction (0.1), Adam 1e-3 with cosine decay over its epochs or its CPU time budget, whichever
  ends first.
"""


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



def _settings_md(s: dict) -> str:
    return (f"* frame sub-sampling: coma-like every {s['coma_step']}th frame, emotions every {s['emo_step']}th "
            f"(apex frames kept)\n* k-fold: k = {s['folds']}; folds run: "
            f"{', '.join(f'{r}: first {n}' for r, n in s['max_folds'].items()) or 'all'}\n"
            f"* S2D-Dec training: {s['s2d_config']}; Neural3DMM: {s['n3dmm_config']}; DL atoms {s['dl_atoms']}, "
            f"{s['dl_iter']} passes\n* each (split, method) result is cached (`training.s2d.result_cache`), so a rerun "
            f"only fits what it has not measured\n* one CPU thread per process (`torch.set_num_threads(1)`), a 2-core machine "
            f"shared with other jobs\n")


def _margin_lines(res: dict, rigs: list[str]) -> list[str]:
    """A table of baseline error minus S2D-Dec error (mm, and % of the baseline): > 0 = S2D-Dec ahead."""
    base = list(dict.fromkeys(m for r in rigs for p, t in res[r].items() if p != "ablation"
                              for m in t if m != "S2D-Dec"))
    if not base:
        return []
    lines = ["| rig / protocol | " + " | ".join(base) + " |", "|---|" + "---|" * len(base),
             "| *paper (CoMA expr.)* | " + " | ".join(
                 f"*{PAPER[m] - PAPER['S2D-Dec']:+.2f} ({100 * (PAPER[m] - PAPER['S2D-Dec']) / PAPER[m]:+.0f} %)*"
                 if m in PAPER else "-" for m in base) + " |"]
    for rig in rigs:
        for proto, table in res[rig].items():
            if "S2D-Dec" not in table or proto == "ablation":
                continue
            s2d = table["S2D-Dec"]["mean_mm"]
            cells = []
            for m in base:
                v = table.get(m, {}).get("mean_mm")
                if v is None:
                    cells.append("-")
                    continue
                d = v - s2d
                cell = f"{d:+.3f} ({100 * d / v:+.0f} %)" if v else f"{d:+.3f}"
                cells.append(cell if d > 0 else f"**{cell}**")
            lines.append(f"| {rig} / {proto} | " + " | ".join(cells) + " |")
    return lines


def render_markdown(st: dict, rigs: list[str], figures: dict, settings) -> str:
    s = st["settings"]
    res, info = st["results"], st["info"]
    command = os.environ.get("FACEMOTION_S2D_COMMAND") or s.get("command") or "python -m training.s2d.evaluate"
    parts = [INTRO, "## How it was run\n\n", "```\n" + command + "\n```\n\n"]
    for rig, cmd in st.get("commands", {}).items():
        parts.append(f"(rig `{rig}` ran in a parallel process: `{cmd}`)\n")
    parts.append(_settings_md(s))
    for rig in rigs:
        if info.get(rig, {}).get("seconds"):
            i = info[rig]
            spent = (f"fit + test time of its {i['results']} results {i['compute_seconds'] / 60:.1f} min "
                     f"({i['cached_results']} of them from the cache of earlier runs); wall time of this run "
                     if "compute_seconds" in i else "wall time ")
            parts.append(f"* rig `{rig}`: {i['data']}; {spent}{i['seconds'] / 60:.1f} min\n")
        elif info.get(rig, {}).get("data"):
            parts.append(f"* rig `{rig}`: {info[rig]['data']} (**still running / incomplete**: protocols "
                         f"finished: {', '.join(res[rig]) or 'none'})\n")
    parts.append("\n" + METHODS)
    parts.append("\n## Table 1 - expression- and identity-independent protocols\n")
    parts.append("Paper (CoMA, expression split): S2D-Dec 0.52, PCA-220 0.76, DL-3DMM 0.86, Neural3DMM 0.75 mm.\n")
    for rig in rigs:
        protos = [p for p in PROTOCOLS if p in res[rig]]
        nf = s["max_folds"].get(rig)
        heads = [PROTOCOLS[p].replace("4-fold", f"{s['folds']}-fold" + (f", folds 1-{nf} run" if nf else ""))
                 for p in protos]
        if protos:
            parts.append(f"\n**rig `{rig}`** (best per column in bold)\n\n"
                         + markdown_table(res[rig], protos, heads) + "\n")
    for rig in rigs:
        protos = [p for p in EXTRAS if p in res[rig]]
        if protos:
            parts.append(f"\n## Table 3 - cross-set (rig `{rig}`, same identity space)\n\n"
                         + markdown_table(res[rig], protos, [EXTRAS[p] for p in protos]) + "\n")
        if "transfer" in res[rig]:
            parts.append(f"\n## Table 2 - transfer of a talking track (rig `{rig}`)\n\n"
                         + " ".join(info[rig]["transfer"]["splits"]) + ". The source's landmark displacements"
                         " are applied to each target's neutral landmarks and decoded on the target; ground "
                         "truth = the same blendshape weights transferred to the target by the synthesiser.\n\n"
                         + markdown_table(res[rig], ["transfer"], ["transfer error (mm)"]) + "\n")
        if "ablation" in res[rig]:
            parts.append(f"\n## Table 4 - loss ablation (rig `{rig}`, "
                         f"{info[rig]['ablation']['splits'][0].split(' (')[0]})\n\n"
                         + markdown_table(res[rig], ["ablation"], ["error (mm)"]) + "\n")
    parts.append("\n## Figures\n")
    for rig in rigs:
        for kind, name in figures.get(rig, {}).items():
            what = "Fig. 4 - cumulative per-vertex error" if kind == "cumulative" else \
                "Fig. 5 - mean per-vertex error (expression protocol) on the mean neutral"
            parts.append(f"\n{what}, rig `{rig}`:\n\n![{kind} {rig}](img/{name})\n")
    lines = _margin_lines(res, rigs)
    if lines:
        parts.append("\n## S2D-Dec vs the baselines\n\nBaseline error minus S2D-Dec error, mm (and % of the "
                     "baseline's error); positive = S2D-Dec ahead, **bold = the baseline wins**.\n\n"
                     + "\n".join(lines) + "\n")
    notes = s.get("notes")
    if notes:
        parts.append("\n## Discussion\n\n" + notes + "\n")
    parts.append("\n## Details\n")
    for rig in rigs:
        for proto, inf in info.get(rig, {}).items():
            if not isinstance(inf, dict):
                continue
            parts.append(f"\n**{rig} / {proto}**\n\n" + "\n".join(f"* {x}" for x in inf.get("splits", [])) + "\n")
            if inf.get("seconds"):
                parts.append("* seconds (fit + test, all folds): "
                             + ", ".join(f"{m} {v:.0f}" for m, v in inf["seconds"].items()) + "\n")
            for m, dets in inf.get("details", {}).items():
                if any(dets):
                    parts.append(f"* {m}: " + "; ".join(
                        ", ".join(f"{k.rstrip('_')} {_num(v)}" for k, v in d.items()) for d in dets) + "\n")
    return "".join(parts)


def _num(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


#: the blocks of docs/s2d.md that other scripts write (kept when the report reruns):
#: :mod:`benchmarks.decoder_quality`, :mod:`training.s2d.nonlinear` and ``evaluate --refine``
MARK = ("<!-- decoder-quality -->", "<!-- /decoder-quality -->")
NONLINEAR_MARK = ("<!-- nonlinear -->", "<!-- /nonlinear -->")
REFINE_MARK = ("<!-- refinements -->", "<!-- /refinements -->")
MARKS = (MARK, NONLINEAR_MARK, REFINE_MARK)


def marked_block(markdown: str, mark: tuple[str, str] = MARK) -> str | None:
    """The ``mark`` block of ``markdown`` (markers included), or None."""
    if mark[0] in markdown and mark[1] in markdown:
        return mark[0] + markdown.split(mark[0], 1)[1].split(mark[1], 1)[0] + mark[1] + "\n"
    return None


def splice(markdown: str, block: str, mark: tuple[str, str] = MARK) -> str:
    """``markdown`` with the ``mark`` block replaced by ``block`` (inserted before ``## Details`` if absent)."""
    if mark[0] in markdown and mark[1] in markdown:
        head, rest = markdown.split(mark[0], 1)
        return head + block.rstrip("\n") + rest.split(mark[1], 1)[1]
    at = markdown.find("\n## Details")
    at = len(markdown) if at < 0 else at + 1
    return markdown[:at] + block + "\n" + markdown[at:]
