"""The methods compared by the S2D-Dec evaluation, each with ``fit(train FaceData) -> self`` and
``predict(lm_disp (B, 68, 3) mm, neutrals (B, N, 3) mm) -> (B, N, 3)`` dense displacements in mm.

:class:`S2DMethod` wraps the S2D-Dec trainer (:func:`training.s2d.train.train_s2d` /
:func:`training.s2d.train.predict`); its ``config`` overrides the trainer's defaults (epochs, loss
weights for the ablation). :func:`make_factories` builds a fresh instance of every compared method.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from training.cache import cache_root
from training.data.dataset import FaceData

from .baselines import DL3DMM, PCA3DMM


class S2DMethod:
    """S2D-Dec trained with :func:`training.s2d.train.train_s2d` and ``config`` overrides."""

    def __init__(self, name: str = "S2D-Dec", **config):
        self.name = name
        self.config = config
        self.decoder = None

    def fit(self, data: FaceData) -> S2DMethod:
        from .checkpoint import load_decoder
        from .train import TrainConfig, train_s2d

        out = Path(tempfile.mkdtemp(prefix="s2d_eval_", dir=_ckpt_dir()))
        cfg = TrainConfig(out=str(out), **{"progress": False, "threads": 1, **self.config})
        self.decoder = load_decoder(train_s2d(data, cfg))
        self.log_ = (out / "train.log").read_text() if (out / "train.log").is_file() else ""
        shutil.rmtree(out, ignore_errors=True)  # checkpoints stay out of the repo and off the disk
        return self

    def predict(self, lm_disp: np.ndarray, neutrals: np.ndarray | None = None) -> np.ndarray:
        from . import train

        return np.asarray(train.predict(self.decoder, np.asarray(lm_disp, np.float32)), np.float32)


def _ckpt_dir() -> Path:
    path = cache_root("s2d_eval")
    path.mkdir(parents=True, exist_ok=True)
    return path


def method_configs(settings) -> dict[str, dict]:
    """{method name: the settings its result depends on} (keys of the evaluation's result cache)."""
    s = settings
    return {"S2D-Dec": dict(s.s2d_config), "PCA-38": {"k": 38}, "PCA-220": {"k": 220},
            "DL-3DMM": {"atoms": s.dl_atoms, "iter": s.dl_iter}, "Neural3DMM": dict(s.n3dmm_config)}


def make_factories(settings, hierarchy=None, include: tuple[str, ...] | None = None) -> dict[str, Callable[[], object]]:
    """{method name: zero-argument constructor} of the compared methods for ``settings``."""
    from .baselines.neural3dmm import Neural3DMM

    s = settings
    out: dict[str, Callable[[], object]] = {
        "S2D-Dec": lambda: S2DMethod("S2D-Dec", **s.s2d_config),
        "PCA-38": lambda: PCA3DMM(38),
        "PCA-220": lambda: PCA3DMM(220),
        "DL-3DMM": lambda: DL3DMM(s.dl_atoms, max_iter=s.dl_iter),
        "Neural3DMM": lambda: Neural3DMM(hierarchy, progress=False, **s.n3dmm_config),
    }
    if include is not None:
        out = {k: v for k, v in out.items() if k in include}
    return out
