"""Export an S2D decoder to ONNX with its contract, and its template face as ``face.ply``.

Contract: input ``landmark_displacement`` float32 (B, 68, 3) mm -> output ``displacement`` float32
(B, N, 3) mm; spiral neighbourhoods and up-sampling are Gathers on constant index tensors.

    python -m export.export_decoder CHECKPOINT.pt models/decoder.onnx [--face models/face.ply]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime.mesh_io import faces_hash, write_mesh

from .metadata import decoder_metadata
from .onnx_export import export_onnx

INPUTS = ("landmark_displacement",)
OUTPUTS = ("displacement",)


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


def export_decoder_checkpoint(checkpoint: str | os.PathLike, path: str | os.PathLike,
                              face: str | os.PathLike | None = None) -> Path:
    """Export a ``training.s2d`` checkpoint (and optionally its neutral as ``face``)."""
    from training.s2d.checkpoint import decoder_from_checkpoint, load_checkpoint

    ckpt = load_checkpoint(checkpoint)
    module = decoder_from_checkpoint(ckpt)
    faces = np.asarray(ckpt["faces"], dtype=np.int64)
    n = int(ckpt["num_vertices"])
    topo = str(ckpt.get("topology_hash") or faces_hash(faces, n))
    if topo != faces_hash(faces, n):
        raise ValueError(f"checkpoint topology_hash {topo} does not match its faces ({faces_hash(faces, n)})")
    out = export_decoder(module, path, num_vertices=n, topology_hash=topo,
                         landmarks=np.asarray(ckpt["landmarks"], dtype=np.int64),
                         training_data=str(ckpt.get("data_source", "")),
                         training_command=str(ckpt.get("train_command", "")))
    if face is not None:
        write_face(face, np.asarray(ckpt["neutral"], dtype=np.float64), faces)
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--face", type=Path, default=None, help="also write the template neutral here (.ply)")
    args = ap.parse_args(argv)
    print(export_decoder_checkpoint(args.checkpoint, args.out, args.face))


if __name__ == "__main__":
    main()
