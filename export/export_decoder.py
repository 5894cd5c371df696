"""Export an S2D decoder to ONNX with its contract, and its template face as ``face.ply``.

Contract: input ``landmark_displacement`` float32 (B, 68, 3) mm -> output ``displacement`` float32
(B, N, 3) mm; spiral neighbourhoods and up-sampling are Gathers on constant index tensors.

A checkpoint is exported as :class:`export.fast_graph.FastS2D` (the same function as the trained
``S2DDecoder``, reordered for onnxruntime; its speed is measured in docs/performance.md) and checked against the
torch decoder (max |torch - onnxruntime| <= :data:`PARITY_MM`); ``--plain-graph`` exports the module as is.

    python -m export.export_decoder CHECKPOINT.pt models/decoder.onnx [--face models/face.ply] [--plain-graph]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime.mesh_io import faces_hash, write_mesh

from .fast_graph import FastS2D
from .metadata import decoder_metadata
from .onnx_export import export_onnx, max_abs_errors

INPUTS = ("landmark_displacement",)
OUTPUTS = ("displacement",)
PARITY_MM = 1e-4


def export_decoder(module: torch.nn.Module, path: str | os.PathLike, *, num_vertices: int, topology_hash: str,
                   landmarks: np.ndarray, training_data: str = "", training_command: str = "") -> Path:
    """Export a decoder module (forward(landmark_displacement (B,68,3)) -> (B,N,3)) to ``path``."""
    k = len(landmarks)
    example = (torch.zeros(2, k, 3),)
    meta = decoder_metadata(num_vertices, topology_hash, landmarks, training_data=training_data,
                            training_command=training_command)
    return export_onnx(module, example, path, INPUTS, OUTPUTS, meta)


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
                              face: str | os.PathLike | None = None, fast: bool = True) -> Path:
    """Export a ``training.s2d`` checkpoint (and optionally its neutral as ``face``), as the FastS2D graph
    unless ``fast`` is False; the file is checked against the torch decoder either way."""
    from training.s2d.checkpoint import decoder_from_checkpoint, load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    module = decoder_from_checkpoint(ckpt)
    faces = np.asarray(ckpt["faces"], dtype=np.int64)
    n = int(ckpt["num_vertices"])
    topo = str(ckpt.get("topology_hash") or faces_hash(faces, n))
    if topo != faces_hash(faces, n):
        raise ValueError(f"checkpoint topology_hash {topo} does not match its faces ({faces_hash(faces, n)})")
    landmarks = np.asarray(ckpt["landmarks"], dtype=np.int64)
    graph = FastS2D(module).eval() if fast else module
    out = export_decoder(graph, path, num_vertices=n, topology_hash=topo,
                         landmarks=landmarks,
                         training_data=str(ckpt.get("data_source", "")),
                         training_command=str(ckpt.get("train_command", "")))
    check_parity(module, out, len(landmarks))
    if face is not None:
        write_face(face, np.asarray(ckpt["neutral"], dtype=np.float64), faces)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--face", type=Path, default=None, help="also write the template neutral here (.ply)")
    ap.add_argument("--plain-graph", action="store_true", help="export S2DDecoder as is, not as FastS2D")
    args = ap.parse_args(argv)
    print(export_decoder_checkpoint(args.checkpoint, args.out, args.face, fast=not args.plain_graph))


if __name__ == "__main__":
    main()
