"""Measure a dynamic-int8 (and fp16) variant of the decoder against fp32 on this CPU.

    python -m benchmarks.decoder_int8 [--models models] [--batch 64] [--repeats 20] [--threads 1]

Quantises ``decoder.onnx`` with ``onnxruntime.quantization.quantize_dynamic`` (int8 weights, MatMul/Gemm),
converts a copy to fp16 (``onnxconverter_common`` if installed), times ``--repeats`` runs of a
``--batch``-frame chunk for each and reports the max/mean abs error (mm) vs fp32 on landmark
displacements drawn at the scale of ``--scale`` mm. Writes ``docs/results/onnx_int8.json``. A variant
ships only if it is faster here.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
from facemotion_runtime.session import session_options

REPO = Path(__file__).resolve().parents[1]


def _time(sess: ort.InferenceSession, x: np.ndarray, repeats: int) -> float:
    sess.run(None, {"landmark_displacement": x})  # warm-up
    t = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        sess.run(None, {"landmark_displacement": x})
        t.append(time.perf_counter() - t0)
    return float(np.median(t))


def measure(models: Path, batch: int, repeats: int, threads: int, scale: float) -> dict:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    src = models / "decoder.onnx"
    rng = np.random.default_rng(0)
    x = (rng.standard_normal((batch, 68, 3)) * scale).astype(np.float32)
    variants = {"fp32": src}
    tmp = Path(tempfile.mkdtemp(prefix="facemotion-int8-"))
    quantize_dynamic(str(src), str(tmp / "int8.onnx"), weight_type=QuantType.QInt8)
    variants["int8_dynamic"] = tmp / "int8.onnx"
    try:
        import onnx
        from onnxconverter_common import float16

        onnx.save(float16.convert_float_to_float16(onnx.load(str(src)), keep_io_types=True), str(tmp / "fp16.onnx"))
        variants["fp16"] = tmp / "fp16.onnx"
    except ImportError:
        pass
    out: dict = {"batch": batch, "repeats": repeats, "threads": threads, "input_scale_mm": scale, "variants": {}}
    ref = None
    for name, path in variants.items():
        sess = ort.InferenceSession(str(path), sess_options=session_options(threads),
                                    providers=["CPUExecutionProvider"])
        y = sess.run(None, {"landmark_displacement": x})[0].astype(np.float64)
        ref = y if ref is None else ref
        sec = _time(sess, x, repeats)
        out["variants"][name] = {"bytes": path.stat().st_size, "median_s_per_batch": sec,
                                 "ms_per_frame": 1000 * sec / batch,
                                 "max_abs_err_mm": float(np.abs(y - ref).max()),
                                 "mean_abs_err_mm": float(np.abs(y - ref).mean())}
    fp32 = out["variants"]["fp32"]["median_s_per_batch"]
    for v in out["variants"].values():
        v["speedup_vs_fp32"] = fp32 / v["median_s_per_batch"]
    out["ship"] = [n for n, v in out["variants"].items() if n != "fp32" and v["speedup_vs_fp32"] > 1.05]
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, default=REPO / "models")
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scale", type=float, default=2.0, help="std of the random landmark displacements, mm")
    ap.add_argument("--results", type=Path, default=REPO / "docs" / "results" / "onnx_int8.json")
    args = ap.parse_args(argv)
    res = measure(args.models, args.batch, args.repeats, args.threads, args.scale)
    res["models"] = str(args.models)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
