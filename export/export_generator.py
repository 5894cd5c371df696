"""Export a Motion3DGAN generator to ONNX with its contract.

Contract: inputs ``z`` float32 (B, 128), ``start`` int64 (B,), ``end`` int64 (B,) (label indices) ->
outputs ``srvf`` float32 (B, 29, 68, 3) (unit SRVF; exp at the Karcher mean applied in the graph) and
``amplitude`` float32 (B,) (curve length of the normalised track).

    python -m export.export_generator CHECKPOINT.pt models/generator.onnx
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from .metadata import generator_metadata
from .onnx_export import export_onnx

INPUTS = ("z", "start", "end")
OUTPUTS = ("srvf", "amplitude")


def example_inputs(batch: int = 2, latent_dim: int = 128, num_labels: int = 2,
                   seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Random generator inputs ``(z, start, end)``."""
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(batch, latent_dim, generator=g)
    start = torch.randint(0, num_labels, (batch,), generator=g)
    end = torch.randint(0, num_labels, (batch,), generator=g)
    return z, start, end


def export_generator(module: torch.nn.Module, path: str | os.PathLike, *, labels: Sequence[str],
                     prototypes: np.ndarray, frames: int = 30, latent_dim: int = 128,
                     training_data: str = "", training_command: str = "") -> Path:
    """Export a generator module (forward(z, start, end) -> (srvf, amplitude)) to ``path``."""
    meta = generator_metadata(labels, prototypes, frames=frames, latent_dim=latent_dim,
                              training_data=training_data, training_command=training_command)
    return export_onnx(module, example_inputs(2, latent_dim, len(labels)), path, INPUTS, OUTPUTS, meta)


def export_generator_checkpoint(checkpoint: str | os.PathLike, path: str | os.PathLike,
                                training_data: str | None = None) -> Path:
    """Export a ``training.gan`` checkpoint (``training_data`` overrides the checkpoint's data source)."""
    from training.gan.train import load_checkpoint, load_generator

    ckpt = load_checkpoint(checkpoint)
    module = load_generator(ckpt)
    labels = [str(s) for s in ckpt["labels"]]
    protos = np.asarray(ckpt["prototypes"], dtype=np.float64)
    return export_generator(module, path, labels=labels, prototypes=protos, frames=30,
                            latent_dim=int(ckpt["model_config"].get("noise_dim", 128)),
                            training_data=training_data or str(ckpt.get("data_source", "")),
                            training_command=str(ckpt.get("train_command", "")))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    print(export_generator_checkpoint(args.checkpoint, args.out))


if __name__ == "__main__":
    main()
