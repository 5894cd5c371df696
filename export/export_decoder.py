"""Export an S2D decoder to ONNX with its contract, and its template face as ``face.ply``.

Contract: input ``landmark_displacement`` float32 (B, 68, 3) mm -> output ``displacement`` float32
(B, N, 3) mm; spiral neighbourhoods and up-sampling are Gathers on constant index tensors.

A checkpoint is exported as :mod:`export.fused_graph` (the same function as the trained ``S2DDecoder`` with
the first Linear, the up-samplings and the biases folded into the spiral convolutions: about a third of the
FLOPs; its speed is measured by ``python -m benchmarks.decoder_graphs``, docs/results/decoder_graphs.json) and
checked against the torch decoder (max |torch - onnxruntime| <= :data:`PARITY_MM`); ``--graph fast`` writes
:class:`export.fast_graph.FastS2D` (the graph shipped before, kept as the benchmarks' baseline),
``--graph plain`` the module as is (the reference graph).

    python -m export.export_decoder CHECKPOINT.pt models/decoder.onnx [--face models/face.ply] [--graph fused]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.mesh_io import faces_hash, write_mesh

from .fast_graph import FastS2D
from .fused_graph import DECODE_CHUNK as FUSED_DECODE_CHUNK
from .fused_graph import fuse, fused_model
from .metadata import attach, decoder_metadata
from .onnx_export import FORBIDDEN_OPS, export_onnx, max_abs_errors

INPUTS = ("landmark_displacement",)
OUTPUTS = ("displacement",)
PARITY_MM = 1e-4
GRAPHS = ("plain", "fast", "fused")
DEFAULT_GRAPH = "fused"  # measured fastest (docs/performance.md); the default-model build uses it


def export_decoder(module: torch.nn.Module, path: str | os.PathLike, *, num_vertices: int, topology_hash: str,
                   landmarks: np.ndarray, training_data: str = "", training_command: str = "") -> Path:
    """Export a decoder module (forward(landmark_displacement (B,68,3)) -> (B,N,3)) to ``path``."""
    k = len(landmarks)
    example = (torch.zeros(2, k, 3),)
    meta = decoder_metadata(num_vertices, topology_hash, landmarks, training_data=training_data,
                            training_command=training_command)
    return export_onnx(module, example, path, INPUTS, OUTPUTS, meta)


def export_fused_decoder(s2d: torch.nn.Module, path: str | os.PathLike, *, num_vertices: int, topology_hash: str,
                         landmarks: np.ndarray, training_data: str = "", training_command: str = "") -> Path:
    """Write an ``S2DDecoder`` as the fused graph (:mod:`export.fused_graph`) with the decoder contract."""
    import onnx

    model = fused_model(fuse(s2d), num_landmarks=len(landmarks))
    if {n.op_type for n in model.graph.node} & FORBIDDEN_OPS:
        raise ValueError("the fused graph uses a forbidden op")
    meta = decoder_metadata(num_vertices, topology_hash, landmarks, training_data=training_data,
                            training_command=training_command)
    attach(model, meta | {"decode_chunk": str(FUSED_DECODE_CHUNK)})  # the run size the runtime should use
    path = Path(path)
    with atomic_path(path) as tmp:
        onnx.save_model(model, str(tmp))
    return path


def write_face(path: str | os.PathLike, neutral: np.ndarray, faces: np.ndarray) -> Path:
    """The template neutral (mm) as a binary PLY; its faces hash must match the decoder's."""
    return write_mesh(path, np.asarray(neutral, dtype=np.float64), np.asarray(faces, dtype=np.int64))


def check_parity(reference: torch.nn.Module, path: str | os.PathLike, num_landmarks: int,
                 scale: float = 3.0, batch: int = 5, seed: int = 0) -> float:
    """Max |reference - onnxruntime| (mm) on random landmark displacements; ValueError above :data:`PARITY_MM`."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.randn(batch, num_landmarks, 3, generator=gen) * scale
    err = max_abs_errors(reference, path, {"landmark_displacement": x})["displacement"]
    if not err <= PARITY_MM:
        raise ValueError(f"{path}: exported decoder differs from torch by {err:.3g} mm (> {PARITY_MM} mm)")
    return err


def export_decoder_checkpoint(checkpoint: str | os.PathLike, path: str | os.PathLike,
                              face: str | os.PathLike | None = None, fast: bool = True,
                              graph: str | None = None) -> Path:
    """Export a ``training.s2d`` checkpoint (and optionally its neutral as ``face``) as ``graph`` (one of
    :data:`GRAPHS`; default :data:`DEFAULT_GRAPH`, the plain module if ``fast`` is False); the file is checked
    against the torch decoder either way."""
    from training.s2d.checkpoint import decoder_from_checkpoint, load_checkpoint

    graph = graph or (DEFAULT_GRAPH if fast else "plain")
    if graph not in GRAPHS:
        raise ValueError(f"unknown decoder graph {graph!r}; use one of {', '.join(GRAPHS)}")

    ckpt = load_checkpoint(checkpoint)
    module = decoder_from_checkpoint(ckpt)
    faces = np.asarray(ckpt["faces"], dtype=np.int64)
    n = int(ckpt["num_vertices"])
    topo = str(ckpt.get("topology_hash") or faces_hash(faces, n))
    if topo != faces_hash(faces, n):
        raise ValueError(f"checkpoint topology_hash {topo} does not match its faces ({faces_hash(faces, n)})")
    landmarks = np.asarray(ckpt["landmarks"], dtype=np.int64)
    info = {"num_vertices": n, "topology_hash": topo, "landmarks": landmarks,
            "training_data": str(ckpt.get("data_source", "")), "training_command": str(ckpt.get("train_command", ""))}
    if graph == "fused":
        out = export_fused_decoder(module, path, **info)
    else:
        out = export_decoder(FastS2D(module).eval() if graph == "fast" else module, path, **info)
    check_parity(module, out, len(landmarks))
    if face is not None:
        write_face(face, np.asarray(ckpt["neutral"], dtype=np.float64), faces)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--face", type=Path, default=None, help="also write the template neutral here (.ply)")
    ap.add_argument("--graph", choices=GRAPHS, default=DEFAULT_GRAPH, help="plain S2DDecoder, FastS2D or fused (default)")
    ap.add_argument("--plain-graph", action="store_true", help="the same as --graph plain")
    args = ap.parse_args(argv)
    print(export_decoder_checkpoint(args.checkpoint, args.out, args.face,
                                    graph="plain" if args.plain_graph else args.graph))


if __name__ == "__main__":
    main()
