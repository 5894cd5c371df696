"""Score decoder kinds and ARKit weights on held-out frames whose true weights are known.

For every decoder (:mod:`facemotion_runtime.decoders`) on the frames of
:func:`training.data.synth.heldout.heldout_frames` (new subjects, clean truth):

* ``dense_mm``: mean per-vertex error of its decoded displacements against the true ones;
* for ARKit weights solved from its dense output (``dense``) and from the 68 landmarks (``landmarks``):
  ``weight_mae`` (mean |w - w_true| over the 52 weights and all frames; the true ARKit weights are the
  synthesiser's rig weights mapped by :func:`facemotion_runtime.arkit_rig.arkit_weights`) and
  ``rig_from_weights_mm`` (the face's rig driven by the solved weights against the true mesh).

References on the same frames: ``rig_true_weights_mm`` (the rig driven by the true weights: what the
52-shape representation itself loses, from deformation transfer onto each subject and the merged
``_L``/``_R`` pairs), ``weights_from_true_dense_mae`` (the solver on the true displacements), and any
``baselines`` given (e.g. PCA-220), each as ``<name>_mm``. Work runs in chunks of frames.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from facemotion_runtime.arkit_names import ARKIT_NAMES
from facemotion_runtime.arkit_rig import ArkitRig, arkit_weights
from facemotion_runtime.decoders import Decoder

CHUNK = 128


def _vertex_errors(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    d = np.asarray(pred, np.float32).reshape(truth.shape) - truth
    return np.sqrt((d * d).sum(-1))  # (F, N)


class _Mean:
    def __init__(self):
        self.total, self.count = 0.0, 0

    def add(self, values: np.ndarray) -> None:
        self.total += float(np.sum(values, dtype=np.float64))
        self.count += int(np.size(values))

    @property
    def value(self) -> float:
        return self.total / max(self.count, 1)


def score_kinds(decoders: dict[str, Decoder], held, arkit: ArkitRig,
                baselines: dict[str, Callable[[np.ndarray], np.ndarray]] | None = None) -> dict:
    """The scores described in the module docstring, as a JSON-ready dict."""
    truth_w = arkit_weights(held.shape_names, held.weights).astype(np.float32)
    baselines = baselines or {}
    means: dict[str, _Mean] = {}
    per_shape: dict[str, np.ndarray] = {}

    def acc(key: str, values: np.ndarray) -> None:
        means.setdefault(key, _Mean()).add(values)

    def shape_err(key: str, err: np.ndarray) -> None:
        per_shape[key] = per_shape.get(key, 0.0) + err.sum(0)

    oracle = next(iter(decoders.values()))
    for i in range(0, len(held), CHUNK):
        lm, truth, tw = held.landmark[i:i + CHUNK], held.dense[i:i + CHUNK], truth_w[i:i + CHUNK]
        acc("rig_true_weights_mm", _vertex_errors(arkit.evaluate(tw), truth))
        w = oracle.weights_from_dense(truth)
        acc("weights_from_true_dense_mae", np.abs(w - tw))
        shape_err("weights_from_true_dense", np.abs(w - tw))
        for name, predict in baselines.items():
            acc(f"{name}_mm", _vertex_errors(predict(lm), truth))
        for kind, dec in decoders.items():
            dense = dec.decode(lm)
            acc(f"{kind}.dense_mm", _vertex_errors(dense, truth))
            sources = {"landmarks": dec.weights_from_landmarks(lm)}
            if kind != "rig":
                sources["dense"] = dec.blendshapes(lm, dense) if kind == "linear" and \
                    dec.settings.get("blendshapes", "dense") == "dense" else dec.weights_from_dense(dense)
            for src, w in sources.items():
                acc(f"{kind}.{src}.weight_mae", np.abs(w - tw))
                shape_err(f"{kind}.{src}", np.abs(w - tw))
                acc(f"{kind}.{src}.rig_from_weights_mm", _vertex_errors(arkit.evaluate(w), truth))
    out: dict = {"frames": len(held), "subjects": int(len(held.neutrals)), "seed": int(held.seed),
                 "num_vertices": int(held.dense.shape[1])}
    for key, m in means.items():
        parts = key.split(".")
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = round(m.value, 5)
    out["per_shape_weight_mae"] = {k: {n: round(float(v) / len(held), 4) for n, v in zip(ARKIT_NAMES, err)}
                                   for k, err in per_shape.items()}
    out["true_weight_mean"] = {n: round(float(v), 4) for n, v in zip(ARKIT_NAMES, truth_w.mean(0))}
    return out


def choose(scores: dict, kinds: list[str]) -> tuple[str, dict[str, str]]:
    """(the kind with the lowest ``dense_mm``, per kind the weight source with the lowest ``weight_mae``)."""
    default = min(kinds, key=lambda k: scores[k]["dense_mm"])
    sources = {}
    for k in kinds:
        cands = {s: v["weight_mae"] for s, v in scores[k].items() if isinstance(v, dict) and "weight_mae" in v}
        sources[k] = min(cands, key=cands.get)
    return default, sources
