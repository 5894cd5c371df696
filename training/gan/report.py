"""Render docs/gan.md from the evaluation results of :mod:`training.gan.evaluate`."""

from __future__ import annotations

import numpy as np

from . import report_diagnosis as rd

PATH_NAMES = {"onnx_runtime": "ONNX export via the runtime", "torch_checkpoint": "torch checkpoint, same numpy path"}

_METHOD = """\
## Method (what we implement, and where we differ from the paper/official code)

* Motions are 30-frame transitions of the 68 landmarks, in the subject's normalised neutral frame, encoded
  as unit SRVF (29 samples) + amplitude (curve length), `facemotion_runtime.motion`.
* **Reference point**: the Karcher mean of the training unit SRVFs (`sphere.karcher_mean`). The official
  code uses one fixed training sample and clips inner products at 0.98; we use the Karcher mean and the
  exact `exp`/`log` maps (`training/gan/sphere_torch.py`, a torch twin of `facemotion_runtime.sphere`
  with parity tests).
* **Generator** `G(z, c)`: z (128) + one-hot start and end labels -> FC -> (64 ch x 8) -> 2 x (linear
  up-sampling x2 in time + 1D conv) -> per-sample linear decoder to 204 coordinates, cropped to 29
  samples, projected onto the tangent space at p; `exp_p` gives the unit SRVF. An amplitude head (MLP on
  z + labels) gives the standardised log curve length; the amplitude is `exp(mu + sigma * h)`.
* **Critic**: tangent vector (`log_p` of real SRVFs / `log_p(exp_p(G))` of generated) -> per-sample linear
  encoder (+ labels) -> 2 strided 1D convs -> FC with labels and the standardised log-amplitude -> score.
  The amplitude is therefore trained adversarially (critic input) **and** by the L1 term.
* **Losses**: WGAN-GP, lambda = 10 on interpolates in the tangent space (and amplitude), n_critic = 5;
  generator `1 * L_adv + 10 * L_r`, L_r = L1 between a generated sample and a real one of the same label
  pair in the tangent space (+ its log-amplitude): the paper's loss. Its optimum maps every noise to the
  pair's median, so it pulls the samples together. Two options (issue 14): `--rec-samples m` makes L_r the
  L1 of each real sample to the *nearest* of m generated samples of its pair (`losses.nearest_reconstruction_loss`,
  IMLE-style: for every real motion some noise has to land near it, so the samples spread over the real
  ones), and `--alpha-div w` adds MSGAN's mode-seeking term `w / ratio` (`losses.mode_seeking_ratio`, sample
  distance per noise distance); `--alpha-cls w` adds the cross-entropy of an auxiliary label classifier
  trained on the real motions and frozen (`aux_classifier.py`, AC-GAN style; measured without effect, below). `--alpha-rec` sets the L1 weight, `--init CKPT` fine-tunes a checkpoint.
  Adam betas (0.5, 0.9). The paper's lr 1e-4 and batch
  128 are the `TrainConfig` defaults; the runs below say what they used (on this shared 2-core CPU a 15-minute
  run only reaches a few hundred iterations, so they use lr 5e-4 and batch 64 to get more, faster, steps).
* Sized for CPU: the generator is ~0.22 M parameters (< 1 MB ONNX); one training iteration (5 critic + 1
  generator step at batch 128) takes ~0.3 s on 1 thread of this machine when it is not shared.
* Multi-process training (`torchrun --nproc_per_node K`) splits the batch and all-reduces the gradients
  over gloo (DDP's maths, written out because DDP's reducer does not support the gradient penalty's double
  backward).
"""

_API = """\
## API

* `training.gan.train.train(data, out, cfg=TrainConfig(), resume=False) -> Path` (final.pt);
  CLI `python -m training.gan.train --transitions X.npz --out DIR [--iters --batch --lr --seed --resume
  --max-minutes --alpha-rec --alpha-div --rec-samples --init CKPT]`, unchanged under `torchrun --nproc_per_node K`.
* `python -m training.gan.sweep --rig R --base CKPT --iters N [--variants control,rec1,rec0,ms1,nearest4,nearest8]`:
  the one-change runs (`docs/results/gan_sweep.json`); `--ladder 150,300` scores each variant after each
  iteration count (one run, resumed; `final_<n>.pt` kept), `--reference NAME=CKPT` scores a checkpoint as it is,
  `--anchor-apex` composes as the runtime does, `--json` (the v3 runs: `docs/results/gan_sweep_v3_<rig>.json`).
  A second call with the same settings adds to the JSON and skips what it has.
* `python -m training.gan.evaluate --runs DIR --json J --md M --img-dir I` evaluates `DIR/<rig>/final.pt`
  into other files (the diagnosis `docs/results/gan_diagnosis.json`, a candidate `docs/results/gan_candidate.json`);
  `--render-only` re-renders `docs/gan.md`, `--regoal` recomputes the goal numbers of `--json` from its detail file.
* `training.gan.train.load_generator(checkpoint) -> nn.Module` with the ONNX contract
  `forward(z f32 (B,128), start i64 (B,), end i64 (B,)) -> (srvf f32 (B,29,68,3) unit, amplitude f32 (B,))`
  (`exp_p` inside, `p` a buffer); exports with `torch.onnx.export(..., dynamo=False, opset_version=17)`.
* `facemotion_runtime.compose` (numpy, what `FaceMotion.generate` runs): `compose(gen, neutral, sequence, seed,
  labels, prototypes, count=None, frames=30, start=None, anchor_neutral=True, anchor_apex=True)`,
  `apex_correction(track, apex)`, `transition(...)`,
  `interpolate(gen, neutral, pair_a, pair_b, seed, ...)` (two label pairs), `interpolate_seeds(gen, neutral,
  start, end, seed_a, seed_b, ...)` (two seeds of one pair), `noise`, `start_landmarks`, `onnx_callable(session)`,
  on top of any generator callable `(z, start, end) -> (unit srvf, amplitude)`;
  `training.gan.generate.torch_callable(module)` wraps a checkpoint's module to that contract.
  Checkpoints carry `labels` and `prototypes`.
"""

_METRICS = """\
## Metrics

Tracks are compared as displacements from the neutral (normalised units x mean neutral scale = mm on a
reference face); the distance of two tracks at a frame is the mean over the 68 landmarks of the Euclidean
distance. Generated motions play on the reference face (normalised mean training neutral) from the start
label's prototype (mean training apex displacement); composed sequences play on each held-out subject
from its ground-truth start. "Held-out transitions" include the augmented X->Y ones (real X->Y takes only
exist as the synthesiser's ground truth). The split is by subject (the last 3 of 12 held out).

* **Specificity**: 39 pairs x 64 samples; each sample's per-frame distance to its nearest held-out
  transition of the pair (nearest by frame average). *Real*: each held-out transition to its nearest other
  transition (train or held-out) of the pair.
* **Classification**: random forest (200 trees) on the flattened displacement tracks (every 3rd frame) of the
  training transitions, 156 pair classes; accuracy on the generated samples per pair, averaged. Its
  accuracy on the real held-out transitions is given for reference.
* **Composed**: 5 sequences A->B->C->D and 5 of 10 transitions, x 3 held-out subjects x 64 samples, each
  transition starting from the last generated frame (runtime composition, apex anchor on; also without it for
  the drift table); error per frame against the synthesiser's apex-to-apex transitions;
  `composed_ratio_3` / `composed_ratio_10` = error of the last transition / error of the first. The first
  transition starts on the ground truth (zero error at its first frame), every later one on a generated end,
  so even without drift the first reads lower; `composed_ratio_10_last_to_second` compares two transitions
  that both start on a generated end.
* **Diversity**: mean pairwise distance of the 64 samples of a pair; *real*: of all real transitions of the
  pair (all subjects).
* **Baselines** (`training.gan.baselines`, data only): the *training replay* scores each training transition
  of a pair as a generated sample is scored (nearest held-out): `specificity_training_replay_mm`, its ratio to
  the real spread `specificity_training_replay_ratio` (what a perfect generator gets on `specificity_ratio`), and
  `specificity_ratio_vs_training_replay` = generated / replay; `specificity_frame0_floor_mm`: the prototype start
  to the nearest held-out start, mean over pairs.
* **Drift** (`training.gan.drift`): every transition of the 10-transition sequences also alone from its
  ground-truth start (same noise): `composed_ratio_10_vs_alone`, `composed_to_alone_10_last_to_second`,
  `composed_to_alone_slope_10`, and on the composed errors alone `composed_ratio_10_last3_to_first3`,
  `composed_slope_10` (least-squares slope per transition / mean).
"""


def _f(x, nd=2) -> str:
    return "n/a" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{nd}f}"


GOALS = rd.GOALS

_DRIFT = """\
**Drift (issue 14, goal 2).** The generator is conditioned on the label pair only: its motion `A -> B` is the
move from A's apex to a B apex. In a composed sequence transition i starts at the previous generated end,
which misses its apex; integrated from there, the motion carries that offset into its own end, and the
offsets add up over the sequence (rows "without the apex anchor" below: the composition before this issue,
whose error grows from transition to transition). `facemotion_runtime.compose` now removes each start's
offset from its label's apex linearly along the transition (`compose.apex_correction`, `anchor_apex=True`,
the default of `FaceMotion`): the end lands where the same generated motion lands from the apex, i.e. on the
generator's distribution of B apexes, so the ends keep their diversity but no offset is carried over. A single
transition from a label's apex (what specificity, diversity and classification score) is unchanged. The
table gives both compositions on the same generator and samples (runtime path):
"""


def _goals(results: dict) -> list[str]:
    """The issue's goal numbers per rig (runtime path) with met / missed."""
    rows = [(rig, r["goals"]) for rig, r in results.items() if r.get("goals")]
    if not rows:
        return []
    out = ["", "### Goals (issue 14, ONNX runtime path)", "",
           "| rig | " + " | ".join(f"{k} (goal {op} {v})" for k, (op, v) in GOALS.items()) + " |",
           "|---|" + "---|" * len(GOALS)]
    for rig, g in rows:
        cells = []
        for k, (op, v) in GOALS.items():
            x = g.get(k)
            ok = x is not None and (x >= v if op == ">=" else x <= v)
            cells.append("n/a" if x is None else f"{x:.3f} ({'met' if ok else 'missed'})")
        out.append(f"| {rig} | " + " | ".join(cells) + " |")
    return out


def _earlier_goals(recs: dict, text: str) -> list[str]:
    """An earlier evaluation's goal rows under ``text`` (``{ckpts}``: its checkpoints)."""
    done = {rig: r for rig, r in recs.items() if "skipped" not in r}
    ckpts = ", ".join(f"`{r.get('checkpoint')}`" for r in done.values())
    return ["", text.format(ckpts=ckpts), ""] + _goals({rig: {"goals": {k: r[k] for k in GOALS if k in r}}
                                                        for rig, r in done.items()})[3:]


def _perfect_rows(results: dict, ceilings: dict | None) -> list[str]:
    """The same goals scored on real motions instead of a generator (the bounds of ``training.gan.ceilings``)."""
    rigs = (ceilings or {}).get("rigs", {})
    rows = []
    for rig, r in results.items():
        c = rigs.get(rig)
        if not c or "skipped" in r:
            continue
        perfect = c.get("perfect_generator_beta", {}).get("1.0", {})
        comp = c.get("perfect_generator_composed", {})
        rows.append(f"| {rig} | {_f(perfect.get('diversity_ratio'), 3)} | "
                    f"{_f((r.get('goals') or r).get('specificity_training_replay_ratio'), 3)} | {_f(perfect.get('classification'), 3)} | "
                    f"{_f(comp.get('composed_ratio_3'), 3)} | {_f(comp.get('composed_ratio_10'), 3)} |")
    if not rows:
        return []
    return ["", "What the same goals read on real motions instead of a generator (`python -m training.gan.ceilings`, "
            f"`{ceilings.get('_json', 'docs/results/gan_ceilings.json')}`; specificity from this evaluation's "
            "training replay): the real transitions of each pair played as the runtime plays a generated one "
            "(diversity, classification: `beta` 1 below; composed: `ceilings.replay_generator`), and the training "
            "transitions as the samples of the specificity metric. A goal this row misses cannot be met by any "
            "generator, however good, as the goal is defined.", "",
            "| rig | diversity_ratio | specificity_ratio | classification_mean | composed_ratio_3 | composed_ratio_10 |",
            "|---|---|---|---|---|---|"] + rows


def _drift_table(results: dict) -> list[str]:
    out = ["| rig | composition | error per transition, 3 transitions (mm) | last/first | "
           "error per transition, 10 transitions (mm) | last/first |", "|---|---|---|---|---|---|"]
    for rig, r in results.items():
        if "skipped" in r:
            continue
        m = r["paths"][next(iter(r["paths"]))]
        for name, src in (("apex anchor (runtime)", m), ("without the apex anchor", m.get("without_apex_anchor"))):
            if not src:
                continue
            a, b = src.get("composed_error_by_transition_mm", []), src.get("composed_long_error_by_transition_mm", [])
            out.append(f"| {rig} | {name} | {', '.join(_f(x) for x in a)} | {_f(a[-1] / a[0]) if a else 'n/a'} | "
                       f"{', '.join(_f(x) for x in b)} | {_f(b[-1] / b[0]) if b else 'n/a'} |")
    return out


def _sweep(sweep: dict | None) -> list[str]:
    """The one-change runs of :mod:`training.gan.sweep` (docs/results/gan_sweep.json)."""
    if not sweep:
        return []
    out = ["## What limits diversity: one-change runs (`python -m training.gan.sweep`)", "",
           f"Each run fine-tunes the same checkpoint (`{sweep['base']}`, rig `{sweep['rig']}`, training subjects) for "
           f"{sweep['iters']} iterations with one setting changed, then is scored on the held-out subjects like "
           f"the evaluation (torch path, {sweep['samples']} samples per pair, a 20-tree classifier, so accuracies "
           "read lower than the table above; composed without the apex anchor). Numbers: "
           "`docs/results/gan_sweep.json`.", "",
           "| run | changed | diversity ratio | specificity ratio | accuracy | composed mm (3 transitions) | "
           "train wall s |", "|---|---|---|---|---|---|---|"]
    for name, r in sweep["runs"].items():
        out.append(f"| {name} | {r['changed'] or '-'} | {_f(r['diversity_ratio'])} | {_f(r['specificity_ratio'])} | "
                   f"{_f(100 * r['classification_mean'], 1)}% | "
                   f"{', '.join(_f(x) for x in r['composed_error_by_transition_mm'])} | {_f(r['train_wall_s'], 0)} |")
    return out + [""] + _SWEEP_NOTE.splitlines() + [""]


_LEFT = """\
**What the goals ask and what limits them.** Specificity compares every generated sample with its nearest
*held-out* transition of the pair (3 subjects), the real spread each held-out transition with its nearest
other real one (all 12 subjects); and every generated transition starts on the label's prototype (the mean
training apex) on the reference face, while each subject starts on its own apex. The first frame alone
therefore sits above the real spread (below). In the one-change runs every loss change that spread the samples
raised specificity and lowered the accuracy of the pair classifier; the diversity and specificity goals pull
against each other on this data. Over 10 transitions the apex anchor stops the growth (drift table), but
the first transition starts on the ground truth and every later one on a generated end, which misses the
subject's true apex by the sample's spread: the more diverse the ends, the higher every later transition
reads against the one ground truth, so last/first can sit above 1 without any drift (the earlier, less
diverse generators meet the composed goals with the anchor, the fine-tuned ones not quite;
`composed_ratio_10_last_to_second` in `docs/results/gan.json` compares two transitions that both start on a
generated end). The 7th transition is the hardest of the ten (the spike in the plot) with or without the
anchor."""


_SWEEP_NOTE = """\
Reading: continuing the paper's loss (`control`) hardly moves diversity, so training length is not what
keeps the samples together. Lowering the L1 weight (`rec1`, `rec0`) spreads the samples, and with the L1 gone the
critic alone lets them drift away from the real motions (specificity and accuracy collapse): the L1 term is
what holds them near the data *and* what pulls them to the pair's median. The mode-seeking term (`ms1`)
spreads them with the L1 weight unchanged, so the generator was also partly ignoring its noise. The
nearest-of-m L1 (`nearest4`, `nearest8`) buys diversity at the smallest cost in specificity per unit of
diversity gained, and was used for the full runs. Every change that raised diversity also raised
specificity in these short runs."""


def render(results: dict, command: str, quick: bool, sweep: dict | None = None, before: dict | None = None,
           diagnosis: dict | None = None, sweeps_v3: dict | None = None, candidate: dict | None = None,
           ceilings: dict | None = None, previous: dict | None = None) -> str:
    """docs/gan.md; ``diagnosis`` / ``candidate``: detail records of further evaluations (their JSON file's
    name under ``"_json"``), ``sweeps_v3``: the v3 sweep JSON per file name (:mod:`training.gan.report_diagnosis`)."""
    lines = ["# Motion3DGAN: landmark transitions on the sphere of SRVFs", ""]
    if quick:
        lines += ["> **Quick run** (synthetic stand-in data, a few iterations): a smoke test of the pipeline, "
                  "not a result.", ""]
    lines += [f"Produced by `{command}` (numbers in `docs/results/gan.json`, curves in "
              "`docs/results/gan_detail.json`).", "", "## Results (Table 5)", "",
              "| rig | generator | accuracy (gen.) | accuracy (real test) | specificity mm | real spread mm | "
              "diversity mm | real diversity mm | composed error per transition mm |",
              "|---|---|---|---|---|---|---|---|---|"]
    for rig, r in results.items():
        if "skipped" in r:
            lines.append(f"| {rig} | skipped: {r['skipped']} ||||||||")
            continue
        for path, m in r["paths"].items():
            comp = ", ".join(_f(x) for x in m["composed_error_by_transition_mm"])
            lines.append(f"| {rig} | {PATH_NAMES.get(path, path)} | {_f(100 * m['classification_mean'], 1)}% | "
                         f"{_f(100 * r['classification_real_test'], 1)}% | {_f(m['specificity_mean_mm'])} | "
                         f"{_f(r['specificity_real_mm'])} | {_f(m['diversity_mm'])} | {_f(r['diversity_real_mm'])} | "
                         f"{comp} |")
    lines += _goals(results)
    lines += _perfect_rows(results, ceilings)
    for recs, text in ((before, "The generators before issue 14's training change (the paper's loss, 2,200 iterations: "
                                "{ckpts}; `docs/results/gan_before.json`), scored by the same evaluation, with the apex "
                                "anchor: what the composition alone changes."),
                       (previous, "The previous recipe (v8: the same three fine-tunes from the 2,200-iteration base, "
                                  "without the 2,200 more iterations of the paper's loss before them: {ckpts}; "
                                  "`docs/results/gan_v8.json`), scored by the same evaluation: what the longer base "
                                  "changes.")):
        if recs:
            lines += _earlier_goals(recs, text)
    if candidate:
        lines += [""] + rd.goals_section(candidate, candidate["_json"], "A candidate from the v3 sweep (not shipped)")
    lines += ["", "Both generators of a rig are the same training run (training subjects only): its ONNX export "
              "scored on onnxruntime through `facemotion_runtime.compose` (the numbers a user gets from "
              "`FaceMotion`), and the torch checkpoint through the same numpy composition. Transitions that "
              "end in neutral are anchored on the neutral, as `FaceMotion.generate` does. The shipped "
              "`models/generator.onnx` is trained on every subject, so it is not scored on these held-out subjects: "
              "it is the same recipe (the paper's loss for 2,200 iterations and 2,200 more, then the nearest-of-8 "
              "fine-tune at lr 5e-4, 1e-4 and 2e-5, 1,000 iterations each) applied to the bundle's own generator, and its in-sample spread per label pair "
              "beside the real training transitions is `generator_spread` in `docs/results/export_parity.json` "
              "(`export.generator_spread`). `FaceMotion.variety` (`--variety`, 0..1, default 1) scales the noise: "
              "the trade-off it buys is the truncation table of the ceilings section below."]
    lines += ["", "Goals (issue 14): diversity ratio >= 0.7, specificity ratio <= 1.2, accuracy >= 95%, composed "
              "error last/first <= 1.1 over 3 and over 10 transitions. The paper's Table 5 is on real CoMA data; ours is synthetic (CoMA-like), so the numbers are not comparable.", ""]
    for rig, r in results.items():
        if "skipped" in r or len(r["paths"]) < 2:
            continue
        a, b = list(r["paths"].values())[:2]
        diff = max(abs(np.asarray(a[k], float) - np.asarray(b[k], float)).max()
                   for k in ("specificity_mean_mm", "diversity_mm", "composed_error_by_transition_mm"))
        lines += [f"* **{rig}**: the two generator paths differ by at most {diff:.1e} mm in the distance metrics "
                  f"(accuracy {_f(100 * abs(a['classification_mean'] - b['classification_mean']), 2)} points).", ""]
    for rig, r in results.items():
        if "skipped" in r:
            continue
        m = r["paths"][next(iter(r["paths"]))]
        comp = m["composed_error_by_transition_mm"]
        lines += [f"* **{rig}** ({PATH_NAMES.get(next(iter(r['paths'])))}): accuracy "
                  f"{'meets' if m['classification_mean'] >= 0.95 else 'misses'} the 95% goal; "
                  f"specificity is {m['specificity_mean_mm'] / r['specificity_real_mm']:.1f}x the real spread; "
                  f"samples of one pair spread {m['diversity_mm'] / r['diversity_real_mm']:.2f}x as much as the real "
                  f"transitions do; the composed error goes {' -> '.join(_f(x) for x in comp)} mm over the "
                  f"transitions ({'grows' if comp[-1] > 1.1 * comp[0] else 'stays flat'}, last/first "
                  f"{comp[-1] / comp[0]:.2f}).", ""]
    lines += _DRIFT.splitlines() + [""] + _drift_table(results) + [""] + _LEFT.splitlines() + [""]
    if diagnosis:
        lines += rd.baselines_section(diagnosis, diagnosis["_json"]) + rd.drift_section(diagnosis, diagnosis["_json"])
    for rig, r in results.items():
        if "skipped" in r or not r.get("specificity_real_curve"):
            continue
        m = r["paths"][next(iter(r["paths"]))]
        spec, real = m["curves"]["specificity"], r["specificity_real_curve"]
        lines += [f"* **{rig}**: specificity / real spread at frame 0 (every generated sample on the prototype "
                  f"start) {spec[0] / real[0]:.2f}, at the last frame {spec[-1] / real[-1]:.2f}.", ""]
    for rig, r in results.items():
        if "skipped" in r:
            continue
        lines += [f"### {rig}", "",
                  f"* data: `{r['data_source']}`; {r['train_transitions']} training / {r['test_transitions']} "
                  f"held-out transitions; {r['pairs']} pairs ({r['pairs_without_held_out']} without a held-out "
                  f"transition, left out of specificity), {r['samples_per_pair']} samples each",
                  f"* training: `{r['train_command']}`: {r['train_iterations']} iterations, "
                  f"{_f(r['train_cpu_wall_s'], 0)} s CPU wall time (1 thread, shared 2-core machine); "
                  f"config {r.get('train_config')}"
                  + (f"; fine-tuned from `{r['init']['checkpoint']}` ({r['init']['iterations']} iterations, "
                     f"{_f(r['init']['cpu_wall_s'], 0)} s)" if r.get("init") else ""),
                  f"* ONNX export: `{r.get('onnx')}`",
                  f"* evaluated by: `{r.get('evaluate_command', command)}`",
                  f"* evaluation wall time: {_f(r['eval_wall_s'], 0)} s for both generators "
                  f"(data {_f(r.get('data_wall_s'), 0)} s)", ""]
        for img in r.get("images", []):
            name = img.split("/")[-1]
            lines.append(f"![{name}]({img.removeprefix('docs/')})")
        lines.append("")
    if ceilings:
        lines += rd.ceilings_section(ceilings, ceilings["_json"])
    lines += _sweep(sweep) + rd.sweep_section(sweeps_v3 or {}) + [_METHOD, _API, _METRICS, "## Reproduce", "",
              "```", "python -m training.gan.evaluate --rigs ours,ict   # trains <cache>/gan/<rig>/final.pt if missing",
              "python -m training.gan.train --transitions <cache>/gan/<rig>/train.npz --out <cache>/gan/<rig> "
              "--iters N --batch 64 --lr 5e-4 --seed 0", "python -m training.gan.evaluate --quick   # smoke test (< 60 s)", "```", "",
              "`--max-minutes` stops a run on wall time, so the iteration count depends on the machine's load; "
              "training is deterministic per iteration (resume included), so `--iters <iterations above>` "
              "reproduces a run. Each rig's data is cached under `<cache>/gan/<rig>/` (transitions.npz, "
              "train.npz, composed.npz).", ""]
    return "\n".join(lines)
