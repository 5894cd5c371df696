"""S2D-Dec checkpoints: one ``torch.save`` dict that fully rebuilds the decoder (export relies on it).

Keys: ``state_dict``, ``config`` (decoder settings: landmarks, channels, out, in_scale, out_scale,
sizes, spiral_length, dilation, levels, factor, loss, ...), ``hierarchy`` (the
:meth:`Hierarchy.to_arrays` arrays as tensors, so a checkpoint is self-contained), ``topology_hash``,
``num_vertices``, ``landmarks`` (68,) int64, ``neutral`` (N, 3) float32 template neutral in mm,
``faces`` (F, 3) int64, ``units`` ("mm"), ``train_command``, ``data_source``, ``val_mm`` (best
validation mean per-vertex error, mm), ``epoch``; ``last.pt`` also holds ``optimizer``, ``rng``
(torch RNG state) and ``best_val``. Only tensors, numbers and strings: loads with ``weights_only=True``.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from facemotion_runtime._atomic import atomic_path
from facemotion_runtime.errors import ModelError

from .decoder import S2DDecoder
from .hierarchy import Hierarchy

FORMAT = "facemotion-s2d-checkpoint/1"


def _to_tensor(a) -> torch.Tensor | str:
    a = np.asarray(a)
    if a.dtype.kind in "US":
        return str(a)
    return torch.from_numpy(np.ascontiguousarray(a))


def hierarchy_to_tensors(h: Hierarchy) -> dict:
    return {k: _to_tensor(v) for k, v in h.to_arrays().items()}


def hierarchy_from_tensors(d: dict) -> Hierarchy:
    return Hierarchy.from_arrays({k: v if isinstance(v, str) else v.numpy() for k, v in d.items()})


def save_checkpoint(path: str | os.PathLike, payload: dict) -> Path:
    """Atomically write ``payload`` (see the module docstring) with the format tag added."""
    path = Path(path)
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)
    return path


def load_checkpoint(path: str | os.PathLike) -> dict:
    """The checkpoint dict; raises :class:`ModelError` for a missing or foreign file."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"S2D checkpoint {path} does not exist; train one with python -m training.s2d.train")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated/foreign files
        raise ModelError(f"{path} is not a readable S2D checkpoint ({type(exc).__name__}: {exc}); "
                         "re-train or re-download it") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise ModelError(f"{path} is not an S2D checkpoint of format {FORMAT}; re-train it")
    return ckpt


def decoder_from_checkpoint(ckpt: dict) -> S2DDecoder:
    cfg = ckpt["config"]
    dec = S2DDecoder(hierarchy_from_tensors(ckpt["hierarchy"]), landmarks=int(cfg["landmarks"]),
                     channels=tuple(cfg["channels"]), out=int(cfg["out"]),
                     in_scale=float(cfg["in_scale"]), out_scale=float(cfg["out_scale"]))
    dec.load_state_dict(ckpt["state_dict"])
    return dec.eval()


def load_decoder(path: str | os.PathLike) -> S2DDecoder:
    """The trained :class:`S2DDecoder` of a checkpoint, in eval mode."""
    return decoder_from_checkpoint(load_checkpoint(path))
