"""Speed references for one 30-frame decode, 1 thread, in this process (no intra-op pools anywhere):

* decoder graphs on onnxruntime, in runs of :data:`facemotion_runtime.api.DECODE_CHUNK` frames, as the
  runtime decodes: the shipped file, and on the torch module's own weights the plain export (the reference
  graph), :class:`export.fast_graph.FastS2D` and the fused graph (:mod:`export.fused_graph`);
* torch eager on the same weights (the S2DDecoder module, all 30 frames in one call), and ``torch.compile``
  of it (inductor, CPU) where this machine can compile it -- tried in a child process with a time limit,
  its error recorded where it cannot;
* the cheap decoders an expression rig would use instead: a **linear decoder** (204 landmark coordinates ->
  3N, one float32 GEMM) and a **52-blendshape rig evaluation** (52 weights -> 3N, a GEMM + the neutral), with
  numpy and as the runtime's ``linear`` / ``rig`` kinds run it (:class:`facemotion_runtime.onnx_matmul.MatMulModel`).
Each is the median of interleaved calls (:func:`benchmarks.measure.interleaved_ms`).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from .bench_models import REPO
from .timing import threads as thread_limit

FRAMES = 30
COMPILE_CODE = """
import json, sys, time, torch
torch.set_num_threads(1)
dec = torch.load(sys.argv[1], weights_only=False).eval()
x = torch.randn(30, 68, 3, generator=torch.Generator().manual_seed(0)) * 2
t0 = time.perf_counter()
comp = torch.compile(dec)
with torch.no_grad():
    y = comp(x)
    ref = dec(x)
    compile_s = time.perf_counter() - t0
    times = {}
    for name, f in (("eager", dec), ("compiled", comp)):
        f(x)
        ts = []
        for _ in range(int(sys.argv[2])):
            t = time.perf_counter(); f(x); ts.append((time.perf_counter() - t) * 1e3)
        times[name] = sorted(ts)[len(ts) // 2]
print(json.dumps({"compile_s": compile_s, "eager_ms": times["eager"], "compiled_ms": times["compiled"],
                  "max_abs_mm": float((y - ref).abs().max())}))
"""


def torch_compile(module, workdir: Path, repeats: int = 9, timeout: float = 300) -> dict:
    """``torch.compile`` of ``module`` on 30 frames in a child process: times, or why it did not work."""
    import torch

    path = workdir / "decoder_module.pt"
    torch.save(module, path)
    env = {"PYTHONPATH": f"{REPO}:{REPO / 'runtime'}", "PATH": "/usr/bin:/bin:/usr/local/bin", "OMP_NUM_THREADS": "1"}
    try:
        res = subprocess.run([sys.executable, "-c", COMPILE_CODE, str(path), str(repeats)], capture_output=True,
                             text=True, timeout=timeout, cwd=REPO, env=env)
    except subprocess.TimeoutExpired:
        return {"works": False, "error": f"did not compile within {timeout:.0f} s"}
    if res.returncode != 0:
        lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
        return {"works": False, "error": (lines[-1] if lines else f"exit {res.returncode}")[:300]}
    return {"works": True} | json.loads(res.stdout.strip().splitlines()[-1])


def graph_chunk(sess, default: int) -> int:
    """The ``decode_chunk`` a decoder graph declares in its metadata (the runtime's run size), else ``default``."""
    value = sess.get_modelmeta().custom_metadata_map.get("decode_chunk")
    return int(value) if value else default


def runtime_feeds(x: np.ndarray, chunk: int) -> list[np.ndarray]:
    """The inputs of the decoder runs the runtime makes of ``x`` on 1 thread with runs of at most ``chunk``
    frames (:func:`facemotion_runtime.session.run_inputs`, zero rows padding a run to its size)."""
    from facemotion_runtime.session import run_inputs

    return [feed for _, _, feed in run_inputs(x, chunk, 1)]


def decode_peers(setup, graphs: dict[str, Path], repeats: int, chunk: int) -> dict:
    """Median ms of one 30-frame decode by each reference (see the module docstring) and by each ONNX
    decoder graph in ``graphs`` (name -> file, key ``onnx_<name>_graph``), 1 thread."""
    import onnxruntime as ort
    import torch
    from facemotion_runtime.session import session_options

    from .measure import interleaved_ms

    n = setup.face.num_vertices
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((FRAMES, 68, 3)) * 2).astype(np.float32)
    lin = rng.standard_normal((68 * 3, n * 3)).astype(np.float32) * 1e-2
    blend = rng.standard_normal((52, n * 3)).astype(np.float32) * 1e-2
    weights = rng.uniform(0, 1, (FRAMES, 52)).astype(np.float32)
    neutral = setup.face.neutral.astype(np.float32).reshape(-1)

    def ort_decode(path):
        sess = ort.InferenceSession(str(path), session_options(1), providers=["CPUExecutionProvider"])
        feeds = runtime_feeds(x, graph_chunk(sess, chunk))  # the runs the runtime makes (1 thread)
        return lambda: [sess.run(None, {"landmark_displacement": f}) for f in feeds]

    fns = {f"onnx_{k}_graph": ort_decode(p) for k, p in graphs.items()}
    module = setup.decoder.torch_module.eval()
    xt = torch.from_numpy(x)

    def eager():
        with torch.no_grad():
            return module(xt)

    fns["torch_eager"] = eager
    fns["linear_decoder"] = lambda: x.reshape(FRAMES, -1) @ lin
    fns["rig_52_blendshapes"] = lambda: weights @ blend + neutral
    from facemotion_runtime.onnx_matmul import MatMulModel

    product = MatMulModel(blend, workers=1)  # how the runtime's linear / rig kinds evaluate their shapes
    fns["rig_52_blendshapes_runtime"] = lambda: product(weights, neutral)
    with thread_limit(1):
        res = interleaved_ms(fns, repeats)
    out = {k: v["median_ms"] for k, v in res.items()}
    out["chunk"] = chunk
    for k in graphs:
        out[f"torch_eager_over_{k}_graph"] = out["torch_eager"] / out[f"onnx_{k}_graph"]
    return out
