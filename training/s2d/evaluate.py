"""The S2D-Dec evaluation of the paper (Tables 1-4, Figs. 4-5) on synthetic CoMA-like / emotion data.

    python -m training.s2d.evaluate [--quick] [--rigs ours,ict] --out docs/

For each rig: expression- and identity-independent k-fold cross-validation on ``coma-like``; a
2-expression and a 10-identity hold-out on ``emotions``; on one rig (the first) the cross-set test
(train on coma-like, test on emotions, and back), the transfer of a talking track to unseen subjects
(models trained on all of coma-like) and the loss ablation (Table 4, on expression fold 1, with two
more rows: the paper's constant learning rate, and 3x the epochs, which shows whether S2D-Dec is
training-limited). S2D-Dec trains a fixed number of epochs (deterministic). Methods:
S2D-Dec, PCA-38, PCA-220, DL-3DMM, Neural3DMM (see :mod:`training.s2d.methods`). Errors: mean ± std of
the per-vertex Euclidean error in mm over all test frames x vertices, pooled over folds.
Writes ``<out>/s2d.md``, ``<out>/results/s2d.json`` (``{rig: {protocol: {method: {mean_mm, std_mm}}}}``)
and ``<out>/img/s2d_{cumulative,heatmap}_<rig>.png``; partial results are written after every protocol.
Checkpoints live in the cache dir (``$FACEMOTION_CACHE``) and are deleted after evaluation.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from training.data.dataset import FaceData

from . import protocols as P
from . import refine as R
from .frames import frame_set
from .methods import make_factories, method_configs
from .metrics import ErrorStats, evaluate_method
from .refine_report import write_refinements


@dataclass
class Settings:
    """What one evaluation run does (the defaults are the full run)."""

    rigs: tuple[str, ...] = ("ours", "ict")
    quick: bool = False
    folds: int = 4
    max_folds: dict = field(default_factory=dict)  # rig -> run only the first n folds of each k-fold
    coma_step: int = 10  # frame sub-sampling of coma-like
    emo_step: int = 20  # frame sub-sampling of emotions
    seed: int = 0
    # fixed epoch counts (deterministic, equal across the ablation), cosine learning-rate decay
    s2d_config: dict = field(default_factory=lambda: {"epochs": 12, "schedule": "cosine"})
    n3dmm_config: dict = field(default_factory=lambda: {"epochs": 12, "max_minutes": 2.0})
    dl_atoms: int = 220
    dl_iter: int = 3
    methods: tuple[str, ...] = ("S2D-Dec", "PCA-38", "PCA-220", "DL-3DMM", "Neural3DMM")
    extras_rig: str | None = None  # cross / transfer / ablation on this rig (default: the first)
    transfer_targets: int = 8
    data: str = "preset"  # "preset" (the synthesiser) or "toy" (training.toy.toy_data, for tests)
    protocols: tuple[str, ...] = ()  # run only these protocols (empty: all)
    refine: bool = False  # measure the refinements (training.s2d.refine) instead of writing Tables 1-4
    command: str = ""
    notes: str = ""  # discussion paragraph for docs/s2d.md (from --notes FILE)


def quick_settings(rigs: tuple[str, ...] = ("ours",), data: str = "preset") -> Settings:
    """CI-sized: tiny data, 2-fold (first fold only), a few seconds of training per model."""
    return Settings(rigs=rigs, quick=True, folds=2, max_folds={r: 1 for r in rigs}, coma_step=40, emo_step=60,
                    s2d_config={"epochs": 2, "channels": (16, 16, 8, 8, 8), "schedule": "cosine"},
                    n3dmm_config={"epochs": 2, "max_steps": 20, "enc": (4, 8, 8, 8), "dec": (8, 8, 8, 8, 4)},
                    dl_atoms=16, dl_iter=2, transfer_targets=2, data=data)


def _log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def load_sets(rig: str, s: Settings) -> tuple[FaceData, FaceData]:
    """(coma-like, emotions) of a rig, sub-sampled (quick: a few subjects / labels)."""
    if s.data == "toy":
        from training.toy import toy_data

        return toy_data(6, 6, 10, seed=s.seed), toy_data(8, 4, 10, seed=s.seed + 1)
    from training.data.synth.presets import cached_preset, get_preset, get_rig

    if s.quick:  # a few subjects and labels of each preset, synthesised directly (not cached)
        from training.data.synth.generate import synthesise

        r = get_rig(rig)
        sets = []
        for name, n, labels, step in (("coma-like", 4, ["neutral", "high_smile", "mouth_open", "eyebrow"],
                                       s.coma_step), ("emotions", 6, ["neutral", "happy", "surprise", "sad"],
                                                      s.emo_step)):
            pre = get_preset(name)
            sets.append(synthesise(r, n, labels, {k: pre.recipes[k] for k in labels}, seed=s.seed,
                                   frame_step=step, progress=False, source=f"synth:{name}:{rig}:quick"))
        return sets[0], sets[1]
    coma = cached_preset("coma-like", rig, seed=s.seed, frame_step=s.coma_step, progress=False)
    emo = cached_preset("emotions", rig, seed=s.seed, frame_step=s.emo_step, progress=False)
    return coma, emo


def run_splits(splits: list[P.Split], factories: dict, label: str, configs: dict | None = None,
               also: dict | None = None, refine: list | None = None) -> tuple[dict[str, ErrorStats], dict]:
    """Pooled errors of each method over the splits; ``info`` holds fold names, timings, fit details,
    (``first``) each method's errors on the first split alone and (``also``) its errors on the extra
    test sets ``also`` ({name: FrameSet}) of the models fitted on the first split.

    With ``configs`` ({method: its settings}) each (split, method) result is cached on disk
    (:mod:`training.s2d.result_cache`), so a repeated or extended run (more folds) skips what it has
    already measured. With ``refine`` (per split: its clean test FaceData, or None) each method is also
    scored after the refinements of :mod:`training.s2d.refine`, from the same predictions;
    ``info["refined"]`` holds {method: {variant: RefinedStats}} pooled over the splits."""
    from . import result_cache

    pooled: dict[str, ErrorStats] = {}
    info: dict = {"splits": [], "seconds": {}, "details": {}, "first": {}, "cached": 0, "also": {}, "refined": {}}
    for i, sp in enumerate(splits):
        fs = frame_set(sp.test)
        refiner = clean = None
        n_train = sum(len(t.vertices) for t in sp.train.takes)
        info["splits"].append(f"{sp.name}: {n_train} train / {len(fs)} test frames")
        extra = (also or {}) if i == 0 else {}
        data_key = None if configs is None else result_cache.split_digest(sp.train, sp.test, extra)
        for name, make in factories.items():
            cfg = (configs or {}).get(name, {})
            cfg = cfg if refine is None else {**cfg, "refine": R.settings()}
            key = None if data_key is None else result_cache.key(data_key, name, cfg)
            hit = None if key is None else result_cache.load(key)
            was_cached = hit is not None
            if hit is None:
                t0 = time.time()
                method = make().fit(sp.train)
                fit_s = time.time() - t0
                refined = None
                if refine is not None:
                    if refiner is None:  # from the training side only, once per split
                        refiner = R.build_refiner(sp.train)
                        clean = None if refine[i] is None else frame_set(refine[i])
                    refined = R.score(method, name, fs, clean, refiner)
                    st = refined[R.BEFORE].error
                else:
                    st = evaluate_method(method, fs)
                det = {k: getattr(method, k) for k in ("k99_", "lam_", "n_components_", "retained_", "steps_")
                       if getattr(method, k, None) is not None}
                if getattr(method, "log_", ""):
                    det["epochs"] = sum(1 for ln in method.log_.splitlines() if ln.startswith("epoch"))
                hit = {"stats": st, "details": det, "seconds": time.time() - t0, "fit_seconds": fit_s,
                       "also": {k: evaluate_method(method, v) for k, v in extra.items()}, "refined": refined}
                if key is not None:
                    result_cache.save(key, hit)
            else:
                info["cached"] += 1
            st = hit["stats"]
            pooled[name] = st if name not in pooled else pooled[name].merge(st)
            if i == 0:
                info["first"][name] = st
            info["seconds"][name] = info["seconds"].get(name, 0.0) + hit["seconds"]
            info["details"].setdefault(name, []).append({**hit["details"], "mm": round(st.mean, 3)})  # per split
            for k, v in hit.get("also", {}).items():
                info["also"].setdefault(k, {})[name] = v
            for variant, rs in (hit.get("refined") or {}).items():
                have = info["refined"].setdefault(name, {})
                have[variant] = rs if variant not in have else have[variant].merge(rs)
            _log(f"{label} | {sp.name[:60]} | {name}: {st.mean:.3f} ± {st.std:.3f} mm "
                 f"(fit {hit['fit_seconds']:.0f} s{', from the cache' if was_cached else ''})")
    return pooled, info


def evaluate_rig(rig: str, s: Settings, out: Path, state: dict) -> None:
    """All protocols of one rig into ``state`` (``results``, ``stats``, ``info``); writes after each."""
    from .report import write_outputs

    t_rig = time.time()
    coma, emo = load_sets(rig, s)
    hierarchy = None
    if "Neural3DMM" in s.methods:
        from .hierarchy import build_hierarchy

        template = np.mean([coma.neutrals[k] for k in coma.subjects], axis=0)
        hierarchy = build_hierarchy(template, coma.faces)
    factories = make_factories(s, hierarchy, include=s.methods)
    configs = method_configs(s)
    state.setdefault("mesh", {})[rig] = (np.mean([coma.neutrals[k] for k in coma.subjects], axis=0), coma.faces)
    nf = s.max_folds.get(rig)
    res, stats, info = state["results"].setdefault(rig, {}), state["stats"].setdefault(rig, {}), \
        state["info"].setdefault(rig, {})
    info["data"] = (f"coma-like: {len(coma.subjects)} subjects x {len(coma.labels)} labels, "
                    f"{sum(len(t.vertices) for t in coma.takes)} frames (frame_step {s.coma_step}); emotions: "
                    f"{len(emo.subjects)} subjects x {len(emo.labels)} labels, "
                    f"{sum(len(t.vertices) for t in emo.takes)} frames (frame_step {s.emo_step}); "
                    f"{coma.num_vertices} vertices")
    extras = rig == (s.extras_rig or s.rigs[0])
    clean = R.clean_tests(rig, s, _log)

    def run(proto: str, splits: list[P.Split], figures: bool = False, also: dict | None = None) -> None:
        if s.protocols and proto not in s.protocols:
            return
        refine = None if not s.refine else [clean(sp, proto) for sp in splits]
        stats[proto], info[proto] = run_splits(splits, factories, f"{rig}/{proto}", configs, also=also,
                                               refine=refine)
        res[proto] = {m: st.summary() for m, st in stats[proto].items()}
        if s.refine:  # only the refinements' JSON key and block: Tables 1-4 stay as they are
            state.setdefault("refined", {}).setdefault(rig, {})[proto] = info[proto]["refined"]
            write_refinements(state, s, out)
        else:
            write_outputs(state, s, out, figures=figures)

    # most important first, so a run cut short still has Table 1's two main protocols
    run("expression", P.expression_folds(coma, s.folds)[:nf], figures=True)
    run("identity", P.identity_folds(coma, s.folds)[:nf], figures=True)
    if extras and s.refine:  # the talking-track transfer and the loss ablation are not refined
        run("cross", [P.Split("train coma-like, test emotions", coma, emo)])
    elif extras:
        talk = _talking_set(rig, s)
        run("cross", [P.Split("train coma-like, test emotions", coma, emo)], also=talk and {"transfer": talk[0]})
        if talk:
            _transfer(rig, talk[1], info["cross"].pop("also")["transfer"], res, stats, info)
        _ablation(rig, s, coma, res, stats, info)
        write_outputs(state, s, out, figures=False)
    run("expression_holdout", [P.expression_holdout(emo, 2, s.seed)])
    run("identity_holdout", [P.identity_holdout(emo, 10, s.seed)], figures=True)
    if extras:
        run("cross_reverse", [P.Split("train emotions, test coma-like", emo, coma)])
    if s.refine:
        return
    info["seconds"] = time.time() - t_rig
    parts = [v for v in info.values() if isinstance(v, dict) and isinstance(v.get("seconds"), dict)]
    info["compute_seconds"] = sum(sum(v["seconds"].values()) for v in parts)  # as measured, cached or not
    info["cached_results"] = sum(v.get("cached", 0) for v in parts)
    info["results"] = sum(len(v["details"].get(m, [])) for v in parts for m in v["details"])
    write_outputs(state, s, out)


def _talking_set(rig: str, s: Settings):
    """(the transfer test's FrameSet, its description), or None on toy data."""
    from training.data.synth.presets import get_rig

    from .talking import transfer_set

    if s.data == "toy":
        return None
    targets = tuple(range(901, 901 + s.transfer_targets))
    fs = transfer_set(get_rig(rig), source=900, targets=targets, seed=s.seed, frames=60 if s.quick else 120)
    return fs, (f"talking track of synthetic subject 900 -> subjects {targets[0]}-{targets[-1]} ({len(fs)} frames),"
                " models trained on all of coma-like")


def _transfer(rig: str, what: str, errors: dict, res: dict, stats: dict, info: dict) -> None:
    """Table 2 from the cross protocol's models (trained on all of coma-like) scored on the talking set."""
    stats["transfer"] = errors
    res["transfer"] = {m: st.summary() for m, st in stats["transfer"].items()}
    info["transfer"] = {"splits": [what]}
    for name, st in stats["transfer"].items():
        _log(f"{rig}/transfer | {name}: {st.mean:.3f} ± {st.std:.3f} mm")


def _ablation(rig: str, s: Settings, coma: FaceData, res: dict, stats: dict, info: dict) -> None:
    if "S2D-Dec" not in s.methods:
        return
    from .methods import S2DMethod

    split = P.expression_folds(coma, s.folds)[0]
    names = {"dr": "L_dr only", "dr+pr": "L_dr + L_pr (no weights)", "dr+wpr": "L_dr + L_pr (weighted)"}
    configs = {names[mode]: {**s.s2d_config, "loss": mode} for mode in ("dr", "dr+pr")}
    if s.s2d_config.get("schedule", "constant") != "constant":  # what the learning-rate decay brings
        configs[CONSTANT_LR] = {**s.s2d_config, "schedule": "constant"}
    configs[LONGER] = {**s.s2d_config, "epochs": 3 * s.s2d_config.get("epochs", 12)}  # is it training-limited?
    facs = {name: (lambda name=name: S2DMethod(name, **configs[name])) for name in configs}
    stats["ablation"], info["ablation"] = run_splits([split], facs, f"{rig}/ablation", configs)
    # the weighted-L_pr model is S2D-Dec of expression fold 1 (same split and settings), not retrained
    first = info.get("expression", {}).get("first", {})
    if "S2D-Dec" in first:
        stats["ablation"][names["dr+wpr"]] = first["S2D-Dec"]
    for method, st in first.items():  # the other methods on the same fold, for scale
        if method != "S2D-Dec":
            stats["ablation"][f"{method} (same fold, for reference)"] = st
    res["ablation"] = {m: st.summary() for m, st in stats["ablation"].items()}
    info["ablation"]["splits"].append("L_dr + L_pr (weighted) = S2D-Dec of that fold in the expression protocol; "
                                      "the reference rows are the other methods on that fold")


CONSTANT_LR = "L_dr + L_pr (weighted), constant lr (paper)"
LONGER = "L_dr + L_pr (weighted), 3x the epochs"


def _parallel(argv: list[str], rigs: tuple[str, ...], jobs: int, state: dict, s: Settings, out: Path) -> int:
    """One child process per rig (at most ``jobs`` at a time); the last report merges every rig."""
    import subprocess

    from .report import merged_state, write_outputs

    base, skip = [], False
    for x in argv:  # drop --rigs / --jobs (and their values) from the children's arguments
        if skip:
            skip = False
            continue
        if x in ("--rigs", "--jobs"):
            skip = True
            continue
        if x.startswith(("--rigs=", "--jobs=")):
            continue
        base.append(x)
    import os

    env = {**os.environ, "FACEMOTION_S2D_COMMAND": s.command}  # the docs show this (parent) command
    running: list[subprocess.Popen] = []
    codes = []
    for rig in rigs:
        while len(running) >= jobs:
            running[0].wait()
            codes.append(running.pop(0).returncode)
        running.append(subprocess.Popen([sys.executable, "-m", "training.s2d.evaluate", *base, "--rigs", rig,
                                         "--extras-rig", s.extras_rig or rigs[0]], env=env))
    codes += [p.wait() for p in running]
    cached = merged_state(state, rigs)
    for k in ("results", "stats", "info", "mesh"):
        state[k] = {r: cached[k][r] for r in rigs if r in cached[k]}
    if state["results"]:
        write_outputs(state, s, out)
    return max(codes) if codes else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="S2D-Dec evaluation (paper Tables 1-4, Figs. 4-5).")
    p.add_argument("--quick", action="store_true", help="CI-sized run: tiny data, one fold, seconds of training")
    p.add_argument("--rigs", default=None, help="comma-separated rigs (ours, ict); default ours,ict (quick: ours)")
    p.add_argument("--out", default="docs", help="output folder (s2d.md, results/s2d.json, img/)")
    p.add_argument("--max-folds", default="", help="e.g. 'ict=2': run only the first folds of a rig's k-folds")
    p.add_argument("--methods", default=None, help="comma-separated subset of the methods")
    p.add_argument("--toy", action="store_true", help="use the built-in toy data instead of the synthesiser")
    p.add_argument("--s2d-minutes", type=float, default=None, help="CPU budget of each S2D-Dec training")
    p.add_argument("--n3dmm-minutes", type=float, default=None, help="budget of each Neural3DMM training")
    p.add_argument("--epochs", type=int, default=None, help="epochs of S2D-Dec and Neural3DMM trainings")
    p.add_argument("--schedule", choices=("constant", "cosine"), default=None,
                   help="S2D-Dec learning rate: cosine decay (default) or constant (paper)")
    p.add_argument("--frame-steps", default=None, help="coma-like,emotions frame sub-sampling, e.g. 10,20")
    p.add_argument("--extras-rig", default=None, help="rig of the cross / transfer / ablation tests (default: first)")
    p.add_argument("--jobs", type=int, default=1,
                   help="run the rigs in this many parallel processes (one thread each), then merge")
    p.add_argument("--notes", default=None, help="a markdown file: the discussion paragraph of s2d.md")
    p.add_argument("--protocols", default=None, help="comma-separated subset of the protocols (default: all)")
    p.add_argument("--refine", action="store_true", help="score each method + landmark fit (+ smoothing, S2D-Dec); "
                   "writes only results/s2d.json's 'refinements' and its s2d.md block (training.s2d.refine_report)")
    p.add_argument("--report-only", action="store_true",
                   help="rewrite the outputs from the cached results of an earlier run with the same settings")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    rigs = tuple(a.rigs.split(",")) if a.rigs else (("ours",) if a.quick else ("ours", "ict"))
    s = quick_settings(rigs, "toy" if a.toy else "preset") if a.quick else Settings(rigs=rigs)
    if a.toy:
        s.data = "toy"
    for item in filter(None, a.max_folds.split(",")):
        rig, n = item.split("=")
        s.max_folds[rig] = int(n)
    if a.methods:
        s.methods = tuple(a.methods.split(","))
    if a.protocols:
        s.protocols = tuple(a.protocols.split(","))
    s.refine = a.refine
    if a.extras_rig:
        s.extras_rig = a.extras_rig
    if a.s2d_minutes is not None:
        s.s2d_config["max_minutes"] = a.s2d_minutes
    if a.n3dmm_minutes is not None:
        s.n3dmm_config["max_minutes"] = a.n3dmm_minutes
    if a.epochs is not None:
        s.s2d_config["epochs"] = s.n3dmm_config["epochs"] = a.epochs
    if a.schedule is not None:
        s.s2d_config["schedule"] = a.schedule
    if a.frame_steps:
        s.coma_step, s.emo_step = (int(x) for x in a.frame_steps.split(","))
    s.command = "python -m training.s2d.evaluate " + " ".join(sys.argv[1:] if argv is None else argv)
    if a.notes:
        s.notes = Path(a.notes).read_text().strip()
    out = Path(a.out)
    state: dict = {"results": {}, "stats": {}, "info": {}, "mesh": {}, "settings": asdict(s),
                   "started": time.time()}
    if a.report_only:
        from .report import merged_state, write_outputs

        cached = merged_state(state, rigs)
        for k in ("results", "stats", "info", "mesh"):
            state[k] = {r: cached[k][r] for r in rigs if r in cached[k]}
        if not state["results"]:
            print("no cached results for these settings; run the evaluation first", file=sys.stderr)
            return 1
        state["settings"]["command"] = cached["settings"].get("command", s.command) if "settings" in cached else s.command
        write_outputs(state, s, out)
        return 0
    if a.jobs > 1 and len(rigs) > 1:
        return _parallel(argv if argv is not None else sys.argv[1:], rigs, a.jobs, state, s, out)
    for rig in rigs:
        evaluate_rig(rig, s, out, state)
    _log(f"done in {time.time() - state['started']:.0f} s; wrote {out / 's2d.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
