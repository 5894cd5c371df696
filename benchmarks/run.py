"""The performance benchmark, one command: ``python -m benchmarks.run [--quick] [--out DIR]``.

Full run: writes ``docs/results/performance.json``, ``docs/performance.md`` and ``docs/img/perf_*.png``.
``--quick`` (< 60 s, tiny repeat counts, the small face only, no wheel build) writes to a temporary folder
(or ``--out``) and never to ``docs/``; the smoke test uses it. Everything is measured side by side in one
run, on this machine, with 1 and 2 threads (``--threads``). See :mod:`benchmarks.measure`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from .bench_models import REPO, setups
from .faces_fused import (
    SMALL_ACCURACY,
    SMALL_CHANNELS,
    fused_bundle,
    fused_decoder_onnx,
    is_procedural,
    procedural_setup,
    small_decoder,
    trained_ict_setup,
)
from .floors import copy_gbps, decoder_bytes_per_frame, graph_decode_chunk
from .machine import machine_info
from .peers import decode_peers, torch_compile
from .sgemm_peak import sgemm_gflops

GOALS = {"transition_ms_1_thread": 15.0, "transition_ms_default": 10.0, "ict_transition_ms_1_thread": 50.0,
         "transition_ms_1_thread_back_to_back": 15.0, "transition_ms_default_back_to_back": 10.0,
         "ict_transition_ms_1_thread_back_to_back": 50.0,
         "threads_speedup": 1.5, "threads_speedup_after_idle": 1.5,
         "no_thread_count_slower_than_1": 1.0, "no_thread_count_slower_after_idle": 1.0, "speedup_vs_torch": 5.0, "cold_start_s": 0.5,
         "peak_rss_stream_3000_mb": 200.0, "wheel_mb": 20.0, "rss_growth_mb_stream": 10.0}


def _goals(r: dict) -> dict:
    g = {}

    def check(name: str, value, ok: bool | None) -> None:
        g[name] = {"goal": GOALS[name], "value": value, "met": ok}

    by_face = r["transition_ms_by_face"]
    proc = by_face.get("procedural") or by_face["bundled"]
    check("transition_ms_1_thread", proc["1"], proc["1"] <= GOALS["transition_ms_1_thread"])
    d = proc["default"]
    check("transition_ms_default", d, None if d is None else d <= GOALS["transition_ms_default"])
    if "ict" in by_face:
        check("ict_transition_ms_1_thread", by_face["ict"]["1"], by_face["ict"]["1"] <= GOALS["ict_transition_ms_1_thread"])
    # the same faces and graphs back-to-back (calls in a stream: caches warm, no idle pause before a call)
    if "back_to_back_1" in proc:
        v = proc["back_to_back_1"]
        check("transition_ms_1_thread_back_to_back", v, v <= GOALS["transition_ms_1_thread_back_to_back"])
        v = proc.get("back_to_back_default")
        check("transition_ms_default_back_to_back", v,
              None if v is None else v <= GOALS["transition_ms_default_back_to_back"])
    if "back_to_back_1" in by_face.get("ict", {}):
        v = by_face["ict"]["back_to_back_1"]
        check("ict_transition_ms_1_thread_back_to_back", v, v <= GOALS["ict_transition_ms_1_thread_back_to_back"])
    sp = r["threads_speedup"]
    check("threads_speedup", sp, sp >= GOALS["threads_speedup"])
    worst = r["threads_speedup_worst"]  # the slowest thread count 1..CPUs against 1 thread (1.0: none slower)
    check("no_thread_count_slower_than_1", worst, worst >= GOALS["no_thread_count_slower_than_1"])
    if "threads_speedup_after_idle" in r:  # the same with a 50 ms pause before each call (one interactive call)
        sp, worst = r["threads_speedup_after_idle"], r["threads_speedup_after_idle_worst"]
        check("threads_speedup_after_idle", sp, sp >= GOALS["threads_speedup_after_idle"])
        check("no_thread_count_slower_after_idle", worst, worst >= GOALS["no_thread_count_slower_after_idle"])
    # like for like: torch eager and our onnxruntime decoder file on the same S2D-Dec architecture, 1 thread
    s = r["speedup_vs_torch_same_decoder"]
    check("speedup_vs_torch", s, s >= GOALS["speedup_vs_torch"])
    st = r.get("peak_rss_stream_3000_mb")
    if st is not None:
        check("peak_rss_stream_3000_mb", st, st < GOALS["peak_rss_stream_3000_mb"])
    check("cold_start_s", r["cold_start_s"], r["cold_start_s"] < GOALS["cold_start_s"])
    # the in-memory peak (610 frames held by ``generate``) is reported, not a goal (issue 13, goal 5)
    g["peak_rss_mb"] = {"goal": None, "value": r["peak_rss_mb"], "met": None, "reported": True}
    w = r["wheel_mb"]
    check("wheel_mb", w, None if w is None else w < GOALS["wheel_mb"])
    gr = r["rss_growth_mb_stream"]
    check("rss_growth_mb_stream", gr, gr < GOALS["rss_growth_mb_stream"])
    return g


def _stage(msg: str, t0: float) -> None:
    print(f"[{time.time() - t0:6.0f} s] {msg}", file=sys.stderr, flush=True)


def _isolated_and_floors(roles: dict, main, quick: bool, reps: int, peak: dict, copy_gbps_peak: float,
                         t_start: float) -> dict:
    """Per face: isolated transitions (shipped and fused graph, threads 1..CPUs), the decode peers, and the
    FLOP and byte floors of both graphs (see :mod:`benchmarks.floors`)."""
    from facemotion_runtime.api import DECODE_CHUNK
    from facemotion_runtime.threads import default_threads

    from .flops import decoder_flops_per_frame
    from .isolated import (
        BASELINES,
        back_to_back,
        decoder_kinds,
        default_kind,
        isolated_transitions,
        kind_transitions,
        speedups,
    )

    cpus = default_threads()
    counts = [1] if quick else list(range(1, cpus + 1))
    out: dict = {"isolated": {}, "peers": {}, "floors": {}, "default_threads": cpus, "back_to_back_by_face": {},
                 "default_decoder_kind": default_kind(main.models_dir)}
    seen: dict = {}
    for role, st in roles.items():
        name = st.face.name
        if name in seen:
            continue
        seen[name] = role
        fused = fused_decoder_onnx(st)
        bundles = {"shipped": st.models_dir} | ({"fused": fused_bundle(st, fused)} if fused else {})
        # the procedural face's S2D-Dec is untrained (timing only): also the smaller one (SMALL_CHANNELS)
        small = fused_decoder_onnx(st, small_decoder(st)) if role == "procedural" and st is not main and fused else None
        if small:
            bundles["fused_small"] = fused_bundle(st, small, "fused-small")
        _stage(f"isolated transitions: {name}", t_start)
        out["isolated"][name] = isolated_transitions(bundles, counts, reps, legacy=st.models_dir if st is main else None)
        if st is main:  # the shipped bundle also back-to-back (the threads goal, beside the after-idle rows)
            out["back_to_back"] = back_to_back(st.models_dir, counts, reps)
        # each face's reported graph (see by_face below) back-to-back too, beside its after-idle rows
        chosen = "fused_small" if small else ("fused" if fused and st is not main else "shipped")
        out["back_to_back_by_face"][name] = {"graph": chosen, **(out["back_to_back"] if chosen == "shipped" and st is main
                                                                 else back_to_back(bundles[chosen], counts, reps))}
        if st is main and decoder_kinds(st.models_dir):  # a bundle with several decoder kinds: each one's time
            out["decoder_kinds"] = kind_transitions(st.models_dir, sorted({1, cpus}), reps)
        _stage(f"decode peers: {name}", t_start)
        graphs = {"shipped": st.models_dir / "decoder.onnx", "plain": st.decoder.onnx_path}
        graphs |= ({"fast": st.fast_decoder} if st.fast_decoder else {}) | ({"fused": fused} if fused else {})
        graphs |= {"fused_small": small} if small else {}
        out["peers"][name] = decode_peers(st, graphs, reps, DECODE_CHUNK)
        out["peers"][name].pop("torch_eager_over_fused_small_graph", None)  # torch eager runs the full-size module
        fl = {}
        for g, path in graphs.items():
            flops = decoder_flops_per_frame(path)["total"]
            moved = decoder_bytes_per_frame(path, graph_decode_chunk(path, DECODE_CHUNK))["total"]
            ms = out["peers"][name][f"onnx_{g}_graph"] / 30.0  # measured decoder ms per frame, 1 thread
            import onnx

            nodes = len(onnx.load(str(path), load_external_data=False).graph.node)
            fl[g] = {"flops_per_frame": flops, "bytes_per_frame": moved, "measured_ms_per_frame": ms, "nodes": nodes,
                     "sgemm_floor_ms_per_frame": flops / (peak["1"] * 1e9) * 1e3,
                     "bandwidth_floor_ms_per_frame": moved / (copy_gbps_peak * 1e9) * 1e3}
            fl[g]["sgemm_floor_fraction"] = fl[g]["sgemm_floor_ms_per_frame"] / ms
            fl[g]["bandwidth_floor_fraction"] = fl[g]["bandwidth_floor_ms_per_frame"] / ms
        out["floors"][name] = fl
    if not quick:
        import tempfile

        _stage("torch.compile", t_start)
        with tempfile.TemporaryDirectory() as tmp:
            out["torch_compile"] = torch_compile(main.decoder.torch_module, Path(tmp))
    by_face = {}
    for role, st in roles.items():
        iso = out["isolated"][st.face.name]
        best = min((g for g in iso if g not in BASELINES), key=lambda g: iso[g]["1"]["median_ms"])
        # the bundled face: its bundle as it ships (its default decoder kind); the S2D-Dec faces: the graph
        # export.export_decoder writes today (``fused``)
        # (the procedural face: its smaller S2D-Dec where built, the full-size one beside it)
        g = "fused" if "fused" in iso and st is not main else "shipped"
        g = "fused_small" if "fused_small" in iso else g

        def row(graph: str, iso: dict = iso) -> dict:
            return {"graph": graph, "1": iso[graph]["1"]["median_ms"],
                    "default": iso[graph][str(cpus)]["median_ms"] if str(cpus) in iso[graph] else None}

        by_face[role] = {"face": st.face.name, "vertices": st.face.num_vertices, **row(g), "fastest_graph": best,
                         "fastest_1": iso[best]["1"]["median_ms"]}
        b2b = out["back_to_back_by_face"].get(st.face.name, {})
        if b2b.get("graph") == g:
            by_face[role] |= {"back_to_back_1": b2b["1"]["median_ms"],
                              "back_to_back_default": b2b[str(cpus)]["median_ms"] if str(cpus) in b2b else None}
        if g == "fused_small":
            by_face[role] |= {"channels": list(SMALL_CHANNELS), "accuracy": SMALL_ACCURACY, "full_size": row("fused")}
    out["transition_ms_by_face"] = by_face
    out["threads_speedup_by_graph"] = {k: speedups(v) for k, v in out["isolated"].items()}
    # threads goal: back-to-back calls of the shipped bundle (sustained use); the after-idle ratio (a pause
    # before each call) beside it
    ship, idle = out["back_to_back"], out["isolated"][main.face.name]["shipped"]
    out["threads_speedup"] = ship["1"]["median_ms"] / ship[str(max(counts))]["median_ms"]
    out["threads_speedup_worst"] = min(ship["1"]["median_ms"] / ship[str(t)]["median_ms"] for t in counts)
    out["threads_speedup_after_idle"] = idle["1"]["median_ms"] / idle[str(max(counts))]["median_ms"]
    out["threads_speedup_after_idle_worst"] = min(idle["1"]["median_ms"] / idle[str(t)]["median_ms"] for t in counts)
    os_idle = out["isolated"][main.face.name].get("os_placement")
    if os_idle:  # the same after-idle rows with the helper threads where the OS puts them (same run)
        top = str(max(counts))
        out["threads_speedup_after_idle_os_placement"] = os_idle["1"]["median_ms"] / os_idle[top]["median_ms"]
        out["placement_gain_after_idle"] = os_idle[top]["median_ms"] / idle[top]["median_ms"]
    out["speedup_vs_torch_same_decoder"] = out["peers"][main.face.name]["torch_eager_over_shipped_graph"]
    out["bandwidth_floor_fraction"] = {g: v["bandwidth_floor_fraction"] for g, v in out["floors"][main.face.name].items()}
    out["sgemm_floor_fraction"] = {g: v["sgemm_floor_fraction"] for g, v in out["floors"][main.face.name].items()}
    return out


def run(quick: bool, out: Path, thread_counts: list[int], repeats: int | None = None, subdivided: bool = True) -> dict:
    from . import measure

    t_start = time.time()
    load_before = os.getloadavg()
    reps = repeats or (3 if quick else 20)
    res: dict = {"quick": quick, "machine": machine_info(), "threads": thread_counts}
    _stage("sgemm peak", t_start)
    res["sgemm"] = {str(t): sgemm_gflops(t, n=1024 if quick else 2048, repeats=3 if quick else 7)
                    for t in thread_counts}
    peak = {k: v["peak_gflops"] for k, v in res["sgemm"].items()}
    res["sgemm_peak_gflops"] = peak
    res["copy_bandwidth"] = {"dram": copy_gbps(64 if quick else 256, 3 if quick else 7),
                             "cache": copy_gbps(4, 20 if quick else 200)}
    from .idle_effect import idle_effect

    res["idle_effect"] = idle_effect(repeats=5 if quick else 30)
    _stage("faces and models", t_start)
    faces = setups(include_subdivided=subdivided and not quick, include_ict=not quick)
    roles = {"bundled": faces[0]}
    if is_procedural(faces[0]):
        roles["procedural"] = faces[0]
    elif not quick:
        faces.append(procedural_setup(faces[0].models_dir / "generator.onnx", faces[0].generator))
        roles["procedural"] = faces[-1]
    for i, st in enumerate(faces):
        if st.face.name == "ict":
            faces[i] = roles["ict"] = trained_ict_setup(st)
    res["faces"] = [{"name": s.face.name, "vertices": s.face.num_vertices, "models_dir": str(s.models_dir),
                     "note": s.note} for s in faces]
    res["face_roles"] = {role: st.face.name for role, st in roles.items()}
    main = faces[0]
    res.update(_isolated_and_floors(roles, main, quick, reps, peak, res["copy_bandwidth"]["cache"]["peak_gbps"], t_start))
    # >= 20 runs on the bundled and the ICT face; the subdivided face (vertex scaling only) gets 5
    _stage("30-frame transitions", t_start)
    res["transition"] = {s.face.name: measure.transitions(s, thread_counts, reps if s.face.num_vertices < 20000 else 5,
                                                          warmup=1 if quick or s.face.num_vertices >= 20000 else 2,
                                                          variants=s is faces[0])
                         for s in faces}
    tr = res["transition"][main.face.name]
    iso = res["isolated"][main.face.name]["shipped"]  # the API, one process per thread count
    res["transition_ms"] = {t: iso[t]["median_ms"] for t in tr if t in iso}
    res["torch_eager_ms"] = {t: tr[t]["torch_eager"]["median_ms"] for t in tr}
    res["ort_stages_ms"] = {t: tr[t]["ort_stages"]["median_ms"] for t in tr if "ort_stages" in tr[t]}
    res["speedup_vs_torch"] = {t: res["torch_eager_ms"][t] / res["transition_ms"][t] for t in res["transition_ms"]}
    res["frames_per_s"] = {t: 30e3 / v for t, v in res["transition_ms"].items()}
    batches = [1, 8, 30] if quick else [1, 8, 30, 64, 128]
    _stage("decoder throughput", t_start)
    res["decoder"] = {s.face.name: measure.decoder_throughput(s, thread_counts, batches if s.face.num_vertices < 20000
                                                              else batches[:3], reps, peak)
                      for s in (faces if not quick else faces[:1])}
    d30 = {t: next(r for r in res["decoder"][main.face.name]["by_threads"][t] if r["batch"] == 30)
           for t in res["decoder"][main.face.name]["by_threads"]}
    res["decoder_flops_per_frame"] = res["decoder"][main.face.name]["flops_per_frame_onnx"]["total"]
    res["decoder_gflops"] = {t: r["gflops"] for t, r in d30.items()}
    res["decoder_fraction_of_sgemm_peak"] = {t: r["fraction_of_sgemm_peak"] for t, r in d30.items()}
    _stage("decoder profile", t_start)
    res["decoder_profile"] = measure.decoder_profile(main, runs=2 if quick else 10)
    _stage("decode-chunk sweep", t_start)
    fused_main = fused_decoder_onnx(main)
    res["chunk_sweep"] = measure.chunk_sweep(main, [1, 30] if quick else [1, 4, 8, 16, 30], reps,
                                             extra={"fused_graph": fused_bundle(main, fused_main)} if fused_main else None)
    res["import_s"] = measure.import_times()
    from facemotion_runtime import api

    res["api_decode_chunk"] = getattr(api, "DECODE_CHUNK", getattr(api, "DEFAULT_CHUNK", None))
    _stage("frame scaling", t_start)
    res["frame_scaling"] = measure.frame_scaling(main, [1, 2] if quick else [1, 4, 10, 21], reps)
    _stage("cold start", t_start)
    res["cold_start"] = measure.cold_start(main.models_dir, 1 if quick else 7)
    res["cold_start_s"] = res["cold_start"]["median"]["cold_start_s"]
    frames = [30, 59] if quick else [30, 150, 610, 1200]
    _stage("peak RSS", t_start)
    res["rss"] = measure.peak_rss(main.models_dir, frames, with_load=not quick)
    mem = {r["frames"]: r["maxrss_mb"] for r in res["rss"]["memory"]}
    stream = {r["frames"]: r["maxrss_mb"] for r in res["rss"]["stream"]}
    res["peak_rss_frames"] = max(f for f in mem if f <= 610)  # the 600-frame generation (21 transitions)
    res["peak_rss_mb"] = mem[res["peak_rss_frames"]]
    res["peak_rss_stream_mb"] = stream[max(f for f in stream if f <= 610)]
    # flat in length: growth of the streaming peak from the second-shortest sequence (already past one
    # 64-frame decode chunk in the full run) to the longest
    lengths = sorted(stream)
    res["rss_growth_mb_stream"] = stream[lengths[-1]] - stream[lengths[1]]
    res["rss_growth_frames"] = [lengths[1], lengths[-1]]
    if not quick:  # goal 5: streaming 3,000 frames (104 transitions, 3,017 frames) to a .glb
        res["rss_stream_3000"] = measure._child(["rss", "--models", str(main.models_dir), "--threads", "1",
                                                 "--mode", "stream", "--frames", "3000"])
        res["peak_rss_stream_3000_mb"] = res["rss_stream_3000"]["maxrss_mb"]
    _stage("RSS by chunk", t_start)
    res["rss_by_chunk"] = measure.rss_by_chunk(main.models_dir, 59 if quick else 600, [4] if quick else [1, 4, 8, 64])
    _stage("wheel", t_start)
    res["wheel"] = {"wheel_mb": None, "note": "skipped in --quick"} if quick else measure.wheel_size()
    res["wheel_mb"] = res["wheel"]["wheel_mb"]
    res["goals"] = _goals(res)
    res["loadavg_before_after"] = [list(load_before), list(os.getloadavg())]
    res["elapsed_s"] = time.time() - t_start
    out.mkdir(parents=True, exist_ok=True)
    (out / "performance.json").write_text(json.dumps(res, indent=1) + "\n")
    return res


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="< 60 s smoke run into a temporary folder")
    ap.add_argument("--out", type=Path, default=None, help="folder for performance.json (quick: a temp dir)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=None, help="timed runs per measurement (default 20; quick 3)")
    ap.add_argument("--no-subdivided", action="store_true", help="leave out the 44k-vertex subdivided ICT face")
    args = ap.parse_args(argv)
    if args.quick:
        out = args.out or Path(tempfile.mkdtemp(prefix="facemotion-bench-"))
    else:
        out = args.out or REPO / "docs" / "results"
    res = run(args.quick, out, args.threads, args.repeats, subdivided=not args.no_subdivided)
    if not args.quick:
        from .report import write_report

        docs = REPO / "docs" if args.out is None else out
        write_report(res, docs / "performance.md", docs / "img")
    print(json.dumps({k: res[k] for k in ("transition_ms", "transition_ms_by_face", "threads_speedup", "torch_eager_ms",
                                           "speedup_vs_torch", "speedup_vs_torch_same_decoder", "bandwidth_floor_fraction", "sgemm_peak_gflops",
                                           "cold_start_s", "peak_rss_mb", "wheel_mb")}, indent=1))
    print(f"results: {out / 'performance.json'} ({res['elapsed_s']:.0f} s)")


if __name__ == "__main__":
    main()
