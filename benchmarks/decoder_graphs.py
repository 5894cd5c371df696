"""Side-by-side timing of decoder graphs (plain S2DDecoder export vs FastS2D variants) on one checkpoint.

Exports each graph into ``--out`` (a temp folder, never models/), checks it against torch, then times a
30-frame transition's decode at several frames-per-run chunks, interleaving the variants in every repeat
(the machine is shared: read medians and ratios; CPU ms = process time, wall ms = perf_counter).

    python -m benchmarks.decoder_graphs CHECKPOINT.pt [--repeats 11] [--threads 1] [--out /tmp/fm_fast]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from export.export_decoder import export_decoder
from export.fast_graph import FastS2D
from export.onnx_export import max_abs_errors

VARIANTS = {"plain": None, "fast": {}, "fast_fuse_up": {"fuse_up": True}, "fast_fuse_up_last": {"fuse_up": "last"}}
CHUNKS = (1, 2, 4, 8, 30)


def bench(checkpoint: Path, out: Path, repeats: int, threads: int) -> dict:
    """{variant: {"parity_mm": float, "chunks": {chunk: (median wall ms, median CPU ms)}}}."""
    import onnxruntime as ort

    from training.s2d.checkpoint import load_decoder

    torch.set_num_threads(threads)
    dec = load_decoder(checkpoint)
    x = np.random.default_rng(0).normal(scale=3.0, size=(30, 68, 3)).astype(np.float32)
    sessions, result = {}, {}
    for name, opts in VARIANTS.items():
        module = dec if opts is None else FastS2D(dec, **opts).eval()
        path = export_decoder(module, out / f"{name}.onnx", num_vertices=dec.num_vertices, topology_hash="bench",
                              landmarks=np.arange(68))
        err = max_abs_errors(dec, path, {"landmark_displacement": torch.from_numpy(x)})["displacement"]
        so = ort.SessionOptions()
        so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        sessions[name] = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        result[name] = {"parity_mm": err, "chunks": {}}
    times: dict = {}
    for _ in range(repeats):
        for name, sess in sessions.items():
            for chunk in CHUNKS:
                w0, c0 = time.perf_counter(), time.process_time()
                for i in range(0, len(x), chunk):
                    sess.run(None, {"landmark_displacement": x[i:i + chunk]})
                times.setdefault((name, chunk), []).append(
                    ((time.perf_counter() - w0) * 1e3, (time.process_time() - c0) * 1e3))
    for (name, chunk), t in times.items():
        result[name]["chunks"][chunk] = (statistics.median(w for w, _ in t), statistics.median(c for _, c in t))
    return result


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="fm_fast_"))
    out.mkdir(parents=True, exist_ok=True)
    res = bench(args.checkpoint, out, args.repeats, args.threads)
    print(f"median wall / CPU ms per 30 frames, {args.threads} thread(s), {args.repeats} repeats")
    print(f"{'graph':18s} {'parity mm':>9s}" + "".join(f" {'chunk ' + str(c):>14s}" for c in CHUNKS))
    for name, r in res.items():
        print(f"{name:18s} {r['parity_mm']:9.1e}" +
              "".join(f" {r['chunks'][c][0]:7.1f}/{r['chunks'][c][1]:6.1f}" for c in CHUNKS))


if __name__ == "__main__":
    main()
