"""The machine's two floors for the decoder, measured in the same run as the model timings.

* **copy bandwidth**: ``np.copyto`` of a float32 array, best of a few runs, counted as bytes read + bytes
  written (GB/s), at two sizes: far larger than the caches (``dram``, 256 MB) and the size of a decoder run's
  working set (``cache``, 4 MB: a run of a few frames moves a few MB, so its tensors live in the caches). The
  bandwidth floor uses the ``cache`` figure (the smaller floor);
* **bytes a graph must move**: for every node of an ONNX graph, the bytes of its inputs (activations and
  initializers) and outputs, from one onnxruntime run at ``batch`` frames with every node output exposed
  (:func:`benchmarks.flops._exposed_run`), divided by ``batch``: each tensor read once and written once
  per node, no cache reuse (a Gather reads only the rows it picks, plus its indices). The *bandwidth floor* of a frame is those bytes over the copy bandwidth;
  the *sgemm floor* is the counted FLOPs over the sgemm peak (:mod:`benchmarks.sgemm_peak`).
"""

from __future__ import annotations

import os
import time

import numpy as np

from .flops import _exposed_run


def copy_gbps(megabytes: float = 256, repeats: int = 5) -> dict:
    """Best and median copy bandwidth (read + write, GB/s) of a ``megabytes`` float32 array."""
    n = int(megabytes * (1 << 20)) // 4
    src = np.ones(n, np.float32)
    dst = np.empty_like(src)
    np.copyto(dst, src)  # touch the pages
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        times.append(time.perf_counter() - t0)
    moved = 2.0 * src.nbytes
    return {"megabytes": megabytes, "peak_gbps": moved / min(times) / 1e9,
            "median_gbps": moved / float(np.median(times)) / 1e9}


def onnx_bytes(path: str | os.PathLike, feeds: dict[str, np.ndarray]) -> dict[str, float]:
    """Bytes read (inputs + initializers) and written (outputs) by the nodes of one run on ``feeds``."""
    model, shapes = _exposed_run(path, feeds)
    sizes = {name: 4.0 * float(np.prod(shape)) if len(shape) else 4.0 for name, shape in shapes.items()}
    read = written = 0.0
    for node in model.graph.node:
        if node.op_type in ("Constant", "Shape", "Reshape", "Unsqueeze", "Squeeze", "Flatten"):
            continue  # metadata or a view: nothing moves
        out = sum(sizes.get(o, 0.0) for o in node.output if o)
        if node.op_type == "Gather":  # reads the rows it picks (as many bytes as it writes) and the indices
            read += out + sizes.get(node.input[1], 0.0) * 2  # int64 indices: 8 bytes each
        else:
            read += sum(sizes.get(i, 0.0) for i in node.input if i)
        written += out
    return {"read": read, "written": written, "total": read + written}


def graph_decode_chunk(path: str | os.PathLike, default: int) -> int:
    """The frames per run a decoder file declares (``decode_chunk`` metadata, as the runtime reads it), else ``default``."""
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(path), load_external_data=False).metadata_props}
    return int(meta["decode_chunk"]) if meta.get("decode_chunk") else default


def decoder_bytes_per_frame(path: str | os.PathLike, batch: int = 4, num_landmarks: int = 68) -> dict[str, float]:
    """Bytes per frame a decoder graph moves at ``batch`` frames per run (weights shared by the batch)."""
    feeds = {"landmark_displacement": np.zeros((batch, num_landmarks, 3), np.float32)}
    return {k: v / batch for k, v in onnx_bytes(path, feeds).items()} | {"batch": batch}
