"""Side-by-side timing of the decoder graphs on the same S2D-Dec weights, with the machine's two floors
measured in the same run.

Graphs (each exported into a temp folder, never models/): ``plain`` (the module exported as is: the reference
graph), ``fast`` (:class:`export.fast_graph.FastS2D`, shipped as models/decoder.onnx before the fused graph)
and ``fused`` (:mod:`export.fused_graph`, what ``export.export_decoder`` writes now); decode only, two measured
alternatives to ``fused``: ``fused_vbc`` (the same graph in the layout it had before issue 13 goal 2: frames before channels, see
:func:`export.fused_graph.fused_model`), ``fused_mesh_order`` (and ``fused_small_mesh_order``: the same graph with its
last level in mesh order, as before that level was sorted by its number of terms, :func:`export.fused_graph.fuse`) and
``sparse_fed`` (:mod:`benchmarks.sparse_graph`: ``SparseToDenseMatMul`` with CSR matrices fed at run time).
Faces: ``procedural``
(the benchmark's untrained S2D-Dec on the procedural face, 5,094 vertices, :func:`benchmarks.bench_models.
decoder_pair`) and ``ict`` (the trained S2D-Dec of the ICT bundle, 11,248 vertices, from its cached
checkpoint :data:`benchmarks.faces_fused.ICT_CHECKPOINT`; an untrained one on the ICT face where that is not
on the machine: the timings do not depend on the weights).

Per repeat and graph, interleaved, 1 onnxruntime thread, per-process CPU time (and wall time):

* ``decode``: the decoder alone on one 30-frame transition's landmark displacements, in runs of the graph's
  ``decode_chunk`` as the runtime makes them on 1 thread (:func:`benchmarks.peers.runtime_feeds`: at most 32
  frames a run for the fused graph, padded to a multiple of 8; the runtime's 4 for the others), and for the
  fused graph also at the other run sizes of :data:`CHUNKS`;
* ``transition``: ``FaceMotion.generate(["neutral", "high_smile"])`` (generator, decoder, the rest) on a
  models folder with the shipped generator, that decoder and its face, ``threads=1``.

Floors (:mod:`benchmarks.floors`, :mod:`benchmarks.sgemm_peak`), measured before and after the timings:
the sgemm peak (1 thread) on the FLOPs the graph counts (:func:`benchmarks.flops.decoder_flops_per_frame`)
and the copy bandwidth (4 MB, in-cache) on the bytes its nodes move at 16 frames per run
(:func:`benchmarks.floors.decoder_bytes_per_frame`); ``*_floor_fraction`` = floor time / measured time.

    python -m benchmarks.decoder_graphs [--faces procedural ict] [--repeats 21] [--json docs/results/decoder_graphs.json]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from export.fused_graph import DECODE_CHUNK as FUSED_CHUNK

from .peers import runtime_feeds

GRAPHS = ("plain", "fast", "fused")
DECODE_ONLY = ("fused_vbc", "fused_mesh_order", "sparse_fed")
CHUNKS = (8, 16, 30, 32)  # extra run sizes timed for the fused graph
LABELS = ["neutral", "high_smile"]
FRAMES = 30
BYTES_BATCH = 16


def face_decoder(name: str):
    """``(torch S2DDecoder, benchmarks.bench_models.Face, note)`` of a face role."""
    from .bench_models import Face, decoder_pair

    if name == "procedural":
        from training.data.procedural.face_rig import make_rig

        rig = make_rig()
        face = Face("procedural", np.asarray(rig.neutral), np.asarray(rig.faces, np.int64),
                    np.asarray(rig.landmarks, np.int64))
        return decoder_pair(face).torch_module.eval(), face, "untrained S2DDecoder (benchmarks.bench_models)"
    if name == "ict":
        from training.s2d.checkpoint import decoder_from_checkpoint, load_checkpoint

        from .faces_fused import ICT_CHECKPOINT

        if not ICT_CHECKPOINT.is_file():  # timing does not depend on the weights (benchmarks.faces_fused)
            from .bench_models import ict_face

            face = ict_face()
            return (decoder_pair(face).torch_module.eval(), face,
                    f"untrained S2DDecoder on the ICT face (no checkpoint at {ICT_CHECKPOINT})")
        ckpt = load_checkpoint(ICT_CHECKPOINT)
        face = Face("ict", np.asarray(ckpt["neutral"], np.float64), np.asarray(ckpt["faces"], np.int64),
                    np.asarray(ckpt["landmarks"], np.int64))
        return decoder_from_checkpoint(ckpt).eval(), face, f"trained S2D-Dec ({ICT_CHECKPOINT})"
    raise SystemExit(f"unknown face {name!r}: use procedural or ict")


def export_graphs(module, face, out: Path) -> dict[str, Path]:
    """Each graph of :data:`GRAPHS` of ``module`` as ``out/<graph>.onnx``."""
    import torch
    from facemotion_runtime.mesh_io import faces_hash

    from export.export_decoder import export_decoder, export_fused_decoder
    from export.fast_graph import FastS2D

    info = {"num_vertices": face.num_vertices, "topology_hash": faces_hash(face.faces, face.num_vertices),
            "landmarks": face.landmarks, "training_data": "benchmark"}
    with torch.no_grad():
        return {"plain": export_decoder(module, out / "plain.onnx", **info),
                "fast": export_decoder(FastS2D(module).eval(), out / "fast.onnx", **info),
                "fused": export_fused_decoder(module, out / "fused.onnx", **info)}


def make_bundles(face, graphs: dict[str, Path], generator: Path, out: Path) -> dict[str, Path]:
    """A models folder per graph: the shipped generator, that decoder, the face."""
    from export.export_decoder import write_face
    from export.manifest import write_manifest

    dirs = {}
    for name, path in graphs.items():
        d = out / f"bundle-{name}"
        d.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(generator, d / "generator.onnx")
        shutil.copyfile(path, d / "decoder.onnx")
        write_face(d / "face.ply", face.neutral, face.faces)
        write_manifest(d, ["generator.onnx", "decoder.onnx", "face.ply"])
        dirs[name] = d
    return dirs


def _session(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = 1, 1
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def _timed(store: list, fn, *args, **kwargs) -> None:
    w0, c0 = time.perf_counter(), time.process_time()
    fn(*args, **kwargs)
    store.append(((time.perf_counter() - w0) * 1e3, (time.process_time() - c0) * 1e3))


def _decode(sess, x: np.ndarray, chunk: int) -> None:
    _decode_with(lambda f: sess.run(None, {"landmark_displacement": f}), x, chunk)


def _decode_with(run, x: np.ndarray, chunk: int) -> None:
    for feed in runtime_feeds(x, chunk):  # the runs the runtime makes on 1 thread (padded where it pads)
        run(feed)


def decode_only(module, out: Path, small=None) -> dict:
    """``{name: (run(x) -> displacements, onnx path or None)}`` of :data:`DECODE_ONLY` on ``module``'s weights
    (and ``fused_small_mesh_order`` on ``small``'s, if given)."""
    import onnx

    from export.fused_graph import fuse, fused_model

    from .sparse_graph import SparseFedDecoder

    def graph(name: str, model) -> tuple:
        path = out / f"{name}.onnx"
        onnx.save_model(model, str(path))
        sess = _session(path)
        return lambda x: sess.run(None, {"landmark_displacement": x})[0], path

    runs = {"fused_vbc": graph("fused_vbc", fused_model(fuse(module), layout="vbc")),
            # the last level in mesh order, as before issue 13 sorted it (export.fused_graph.fuse)
            "fused_mesh_order": graph("fused_mesh_order", fused_model(fuse(module, sort_last=False))),
            "sparse_fed": (SparseFedDecoder(fuse(module)).run, None)}
    if small is not None:
        runs["fused_small_mesh_order"] = graph("fused_small_mesh_order", fused_model(fuse(small, sort_last=False)))
    return runs


def floors() -> dict:
    from .floors import copy_gbps
    from .sgemm_peak import sgemm_gflops

    return {"sgemm_gflops": sgemm_gflops(1)["peak_gflops"], "copy_gbps": copy_gbps(4, repeats=20)["peak_gbps"]}


def bench_face(name: str, repeats: int, models: Path, work: Path) -> dict:
    """All graphs of one face: parity, FLOPs and bytes per frame, interleaved timings, floor fractions."""
    import onnx
    from facemotion_runtime import FaceMotion
    from facemotion_runtime.api import DECODE_CHUNK

    from .floors import decoder_bytes_per_frame, graph_decode_chunk
    from .flops import decoder_flops_per_frame

    module, face, note = face_decoder(name)
    graphs = export_graphs(module, face, work)
    small = None
    if name == "procedural":  # untrained (timing only): also the smaller S2D-Dec (benchmarks.faces_fused)
        graphs["fused_small"], small = export_small(face, work)
    dirs = make_bundles(face, graphs, models / "generator.onnx", work)
    x = np.random.default_rng(0).normal(scale=3.0, size=(FRAMES, 68, 3)).astype(np.float32)
    sessions = {g: _session(p) for g, p in graphs.items()}
    ref = sessions["plain"].run(None, {"landmark_displacement": x[:BYTES_BATCH]})[0]
    res: dict = {"note": note, "num_vertices": face.num_vertices, "graphs": {}}
    extra = decode_only(module, graphs["fused"].parent, small)
    for g, (run, path) in extra.items():
        out = run(x[:BYTES_BATCH])
        if g == "fused_small_mesh_order":  # other weights: against the shipped-layout graph of the same weights
            out = out - sessions["fused_small"].run(None, {"landmark_displacement": x[:BYTES_BATCH]})[0] + ref
        res["graphs"][g] = {"parity_mm_vs_plain": float(np.abs(out - ref).max()), "decode_chunk": FUSED_CHUNK}
        if path is not None:
            res["graphs"][g] |= {"flops_per_frame": decoder_flops_per_frame(path)["total"],
                                 "nodes": len(onnx.load(str(path)).graph.node),
                                 "bytes_per_frame": decoder_bytes_per_frame(path, batch=BYTES_BATCH)["total"]}
    for g, path in graphs.items():
        out = sessions[g].run(None, {"landmark_displacement": x[:BYTES_BATCH]})[0]
        if g == "fused_small":  # other weights: parity against its own torch module
            import torch

            with torch.no_grad():
                out = out - small(torch.from_numpy(x[:BYTES_BATCH])).numpy() + ref
        res["graphs"][g] = {
            "parity_mm_vs_plain": float(np.abs(out - ref).max()), "decode_chunk": graph_decode_chunk(path, DECODE_CHUNK),
            "flops_per_frame": decoder_flops_per_frame(path)["total"], "nodes": len(onnx.load(str(path)).graph.node),
            "bytes_per_frame": decoder_bytes_per_frame(path, batch=BYTES_BATCH)["total"], "file_bytes": path.stat().st_size}
    fms = {g: FaceMotion.load(d, threads=1) for g, d in dirs.items()}
    for g, fm in fms.items():
        fm.generate(LABELS, seed=0)  # sessions + first run
        _decode(sessions[g], x, res["graphs"][g]["decode_chunk"])
    for run, _ in extra.values():
        _decode_with(run, x, FUSED_CHUNK)
    before = floors()
    times: dict = {}
    for r in range(repeats):
        for g in graphs:
            chunk = res["graphs"][g]["decode_chunk"]
            _timed(times.setdefault((g, "decode"), []), _decode, sessions[g], x, chunk)
            _timed(times.setdefault((g, "transition"), []), fms[g].generate, LABELS, seed=r)
            if g == "fused":
                for c in CHUNKS:
                    _timed(times.setdefault((g, f"decode_chunk_{c}"), []), _decode, sessions[g], x, c)
        for g, (run, _) in extra.items():
            _timed(times.setdefault((g, "decode"), []), _decode_with, run, x, FUSED_CHUNK)
    after = floors()
    peak = max(before["sgemm_gflops"], after["sgemm_gflops"])
    bw = max(before["copy_gbps"], after["copy_gbps"])
    res["floors"] = {"before": before, "after": after, "sgemm_gflops": peak, "copy_gbps": bw}
    for (g, what), t in times.items():
        res["graphs"][g][f"{what}_ms"] = {"cpu": statistics.median(c for _, c in t), "wall": statistics.median(w for w, _ in t)}
    for r in res["graphs"].values():
        ms_frame = r["decode_ms"]["cpu"] / FRAMES
        if "flops_per_frame" in r:
            r["sgemm_floor_fraction"] = r["flops_per_frame"] / (peak * 1e9) * 1e3 / ms_frame
            r["bandwidth_floor_fraction"] = r["bytes_per_frame"] / (bw * 1e9) * 1e3 / ms_frame
    fast, fused = res["graphs"]["fast"], res["graphs"]["fused"]
    for r in res["graphs"].values():
        r["decode_speedup_vs_fast"] = fast["decode_ms"]["cpu"] / r["decode_ms"]["cpu"]
        r["decode_speedup_vs_fused"] = fused["decode_ms"]["cpu"] / r["decode_ms"]["cpu"]
        if "transition_ms" in r:
            r["transition_speedup_vs_fast"] = fast["transition_ms"]["cpu"] / r["transition_ms"]["cpu"]
    # the sorted last level against the same graph in mesh order (full size, and the smaller decoder)
    res["sorted_last_level_speedup"] = {
        g: res["graphs"][f"{g}_mesh_order"]["decode_ms"]["cpu"] / res["graphs"][g]["decode_ms"]["cpu"]
        for g in ("fused", "fused_small") if f"{g}_mesh_order" in res["graphs"]}
    return res


def export_small(face, out: Path):
    """The smaller S2D-Dec (:data:`benchmarks.faces_fused.SMALL_CHANNELS`, untrained) on ``face`` as the fused
    graph ``out/fused_small.onnx``, and the module."""
    import torch
    from facemotion_runtime.mesh_io import faces_hash

    from export.export_decoder import export_fused_decoder
    from training.s2d.decoder import S2DDecoder
    from training.s2d.hierarchy import build_hierarchy

    from .faces_fused import SMALL_CHANNELS

    torch.manual_seed(0)
    module = S2DDecoder(build_hierarchy(face.neutral, face.faces), channels=SMALL_CHANNELS).eval()
    with torch.no_grad():
        path = export_fused_decoder(module, out / "fused_small.onnx", num_vertices=face.num_vertices,
                                    topology_hash=faces_hash(face.faces, face.num_vertices), landmarks=face.landmarks,
                                    training_data="benchmark")
    return path, module


def report(res: dict) -> str:
    lines = [f"load average {res['loadavg_before']} -> {res['loadavg_after']}; {res['repeats']} interleaved repeats, "
             "1 thread, median CPU ms (wall) per 30-frame transition"]
    for face, f in res["faces"].items():
        fl = f["floors"]
        lines.append(f"\n{face} ({f['num_vertices']} vertices; {f['note']}); sgemm peak {fl['sgemm_gflops']:.1f} GFLOP/s, "
                     f"copy {fl['copy_gbps']:.1f} GB/s")
        lines.append(f"{'graph':22s} {'nodes':>5s} {'parity mm':>9s} {'chunk':>5s} {'decode':>15s} {'transition':>15s} "
                     f"{'MFLOP/fr':>8s} {'MB/fr':>6s} {'sgemm fl.':>9s} {'bw fl.':>6s}")
        for g, r in f["graphs"].items():
            tr = r.get("transition_ms")
            fl = (f"{r['flops_per_frame'] / 1e6:8.2f} {r['bytes_per_frame'] / 1e6:6.2f} {r['sgemm_floor_fraction']:9.3f} "
                  f"{r['bandwidth_floor_fraction']:6.3f}" if "flops_per_frame" in r else f"{'n/a':>8s}")
            lines.append(f"{g:22s} {r.get('nodes', 0):5d} {r['parity_mm_vs_plain']:9.1e} {r['decode_chunk']:5d} "
                         f"{r['decode_ms']['cpu']:7.1f} ({r['decode_ms']['wall']:5.1f}) "
                         + (f"{tr['cpu']:7.1f} ({tr['wall']:5.1f}) " if tr else f"{'n/a':>15s} ") + fl)
        fu = f["graphs"]["fused"]
        lines.append("fused at other run sizes: " + ", ".join(
            f"{c}: {fu[f'decode_chunk_{c}_ms']['cpu']:.1f}" for c in CHUNKS) + " CPU ms")
        lines.append("sorted last level vs mesh order (decode): " + ", ".join(
            f"{g} {v:.3f}x" for g, v in f["sorted_last_level_speedup"].items()))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", nargs="+", default=["procedural", "ict"])
    ap.add_argument("--repeats", type=int, default=21)
    ap.add_argument("--models", type=Path, default=Path(__file__).resolve().parents[1] / "models")
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="fm_decoder_graphs_"))
    try:
        res = {"loadavg_before": [round(v, 2) for v in os.getloadavg()], "repeats": args.repeats, "frames": FRAMES,
               "faces": {}}
        for face in args.faces:
            (work / face).mkdir()
            res["faces"][face] = bench_face(face, args.repeats, args.models, work / face)
        res["loadavg_after"] = [round(v, 2) for v in os.getloadavg()]
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(report(res))
    if args.json:
        from facemotion_runtime._atomic import atomic_path

        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
