"""A ``.glb`` of one mesh with a few morph targets played by a weights animation (any basis).

Layout: one scene, one node, one mesh, one triangle primitive with ``POSITION`` (the base), optional
``NORMAL`` (base normals) and ``indices``; ``K`` morph targets (``POSITION`` deltas) named in
``mesh.extras.targetNames``; one ``LINEAR`` weights animation keyed at ``t = i / fps`` for the ``T``
frames plus one key at ``T / fps`` repeating the last frame, so the clip lasts ``T / fps`` seconds and
the last frame is held for one frame period. The vertices at key ``i`` are ``base + weights[i] @ targets``.
Its size is about ``K x N x 12`` bytes of targets plus ``(T + 1) x K x 4`` of weights (8 and 2 quantized).

With ``quantize=True`` the file uses ``KHR_mesh_quantization``: base positions and target deltas are
int16 *normalized* (a vertex attribute is padded to 8 bytes), the node's ``translation``/``scale`` map
them back to metres; the weights are int16 normalized too, each product weight x target split evenly
between the two (:func:`quantize_morph`), so small targets keep a fine step. three.js and Blender read
the extension.

:func:`write_morph_glb` writes such a file; :func:`read_morph_glb` reads one back (in metres).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .glb_io import (
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    SHORT,
    UNSIGNED_INT,
    UNSIGNED_SHORT,
    BinBuilder,
    accessor_array,
    read_glb_chunks,
    write_glb_file,
)
from .gltf import texcoords

QUANTIZATION_EXT = "KHR_mesh_quantization"
_I16 = 32767.0
_TARGET_BLOCK = 8  # targets quantized / decoded at once (bounds the float64 temporaries)


def quantize_unit(x: np.ndarray) -> np.ndarray:
    """Values in [-1, 1] as normalized int16 (glTF decodes ``max(q / 32767, -1)``)."""
    return np.clip(np.round(np.asarray(x, dtype=np.float64) * _I16), -32767, 32767).astype("<i2")


def quantized_frame(base: np.ndarray) -> tuple[np.ndarray, float]:
    """The node ``translation`` (bounding-box centre) and uniform ``scale`` that map [-1, 1] onto ``base``."""
    lo, hi = base.min(0), base.max(0)
    centre = (lo + hi) / 2.0
    scale = float(max((hi - lo).max() / 2.0, 1e-9)) * (1.0 + 1e-6)
    return centre, scale


@dataclass
class QuantizedMorph:
    """Base, targets and weights as a ``KHR_mesh_quantization`` file stores them (see :func:`quantize_morph`)."""

    centre: np.ndarray  # node translation (3,)
    scale: float  # node uniform scale
    base: np.ndarray  # (N, 3) int16 normalized
    targets: np.ndarray  # (K, N, 3) int16 normalized
    weights: np.ndarray  # (T, K) int16 normalized, or float32 when they cannot fit [-1, 1]
    weight_factor: np.ndarray  # (K,) stored weight = weight x factor (before rounding)

    def _unit(self, q: np.ndarray) -> np.ndarray:
        return np.maximum(q.astype(np.float64) / _I16, -1.0)

    def base_metres(self) -> np.ndarray:
        return self.centre + self.scale * self._unit(self.base)

    def targets_metres(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Decoded target deltas (metres) of targets ``start:stop`` (default all): the frame is
        ``base + weights_decoded() @ targets_metres()``."""
        return self.scale * self._unit(self.targets[start:stop])

    def weights_decoded(self) -> np.ndarray:
        return self._unit(self.weights) if self.weights.dtype == np.int16 else self.weights.astype(np.float64)


def quantize_morph(base: np.ndarray, targets: np.ndarray, weights: np.ndarray) -> QuantizedMorph:
    """Quantize base (N, 3), targets (K, N, 3) in metres and weights (T, K) to int16 normalized.

    Each product ``weight x target`` of local amplitude ``P_k = max|w_k| max|t_k| / scale`` is split
    evenly, both factors spanning ``sqrt(P_k)`` of their int16 range, so a small target keeps a fine
    step in the target and in the weight; weights stay float32 if some ``P_k > 1``.
    """
    base = np.asarray(base, dtype=np.float64)
    centre, scale = quantized_frame(base)
    k = len(targets)
    blocks = [slice(j, j + _TARGET_BLOCK) for j in range(0, k, _TARGET_BLOCK)]

    def local(j: slice) -> np.ndarray:  # a block of targets in the node's frame, float64
        return np.asarray(targets[j], dtype=np.float64) / scale

    w = np.asarray(weights, dtype=np.float64)
    tau = np.empty(k)
    for j in blocks:
        tau[j] = np.abs(local(j)).reshape(len(tau[j]), -1).max(1)
    tau = np.where(tau > 0, tau, 1.0)
    m = np.abs(w).max(0)
    m = np.where(m > 0, m, 1.0)
    p = m * tau
    fits = p.max() <= 1.0
    factor = tau / np.sqrt(p) if fits else tau
    tq = np.empty(np.shape(targets), "<i2")
    for j in blocks:  # a few targets at a time: float64 temporaries of one block, not of all K
        tq[j] = quantize_unit(local(j) / factor[j, None, None])
    wq = quantize_unit(w * factor[None, :]) if fits else (w * tau[None, :]).astype(np.float32)
    return QuantizedMorph(centre, scale, quantize_unit((base - centre) / scale), tq, wq, factor)


def write_morph_glb(path: str | os.PathLike, *, base: np.ndarray, faces: np.ndarray, targets: np.ndarray | None,
                    weights: np.ndarray, fps: float, target_names: list[str], normals: np.ndarray | None = None,
                    quantize: bool = False, name: str = "face", asset_extras: dict | None = None,
                    scene_extras: dict | None = None, mesh_extras: dict | None = None,
                    animation_name: str = "expression", quantized: QuantizedMorph | None = None,
                    default_weights: np.ndarray | None = None, uv: np.ndarray | None = None) -> Path:
    """Write base (N, 3) + targets (K, N, 3) in metres and per-frame weights (T, K) as a ``.glb``.

    ``quantize=True`` writes :func:`quantize_morph` of the inputs, or ``quantized`` when given (the
    caller's own quantization of exactly these inputs, e.g. one whose error it has measured; then
    ``targets`` may be None: only the quantized targets are written, so a caller need not keep both).
    ``default_weights`` (K,) are the mesh's rest weights (``mesh.weights``; default 0); ``uv`` (N, 2)
    per-vertex texture coordinates (OBJ convention), written as ``TEXCOORD_0``.
    """
    base = np.asarray(base, dtype=np.float64)
    if targets is None and (quantized is None or not quantize):
        raise InputError("targets are needed unless a quantized morph is given to write")
    targets = quantized.targets if targets is None else np.asarray(targets, dtype=np.float32)
    weights = np.asarray(weights, dtype=np.float32)
    faces = np.asarray(faces, dtype=np.int64)
    n = len(base)
    if targets.ndim != 3 or targets.shape[1:] != (n, 3) or len(targets) == 0:
        raise InputError(f"targets must be (K >= 1, {n}, 3), got {targets.shape}")
    k = len(targets)
    if weights.ndim != 2 or weights.shape[1] != k or len(weights) == 0:
        raise InputError(f"weights must be (T >= 1, {k}), got {weights.shape}")
    if len(target_names) != k:
        raise InputError(f"{k} targets but {len(target_names)} target names")
    if not (np.all(np.isfinite(targets)) and np.all(np.isfinite(weights)) and np.all(np.isfinite(base))):
        raise InputError("base, targets or weights hold NaN or inf; fix the input before writing")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0 or faces.min() < 0 or faces.max() >= n:
        raise InputError(f"faces must be (F, 3) triangles into {n} vertices, got {faces.shape}")
    if not fps > 0:
        raise InputError(f"fps must be > 0, got {fps}")
    gltf: dict = {"asset": {"version": "2.0", "generator": "facemotion-runtime"}
                  | ({"extras": asset_extras} if asset_extras else {})}
    out = BinBuilder(gltf)
    node: dict = {"mesh": 0, "name": name}
    if quantize:
        qm = quantized if quantized is not None else quantize_morph(base, targets, weights)
        if qm.targets.shape != targets.shape or qm.weights.shape != weights.shape:
            raise InputError("the quantized morph does not match the targets and weights given")
        node["translation"] = [float(x) for x in qm.centre]
        node["scale"] = [qm.scale] * 3
        pos = out.accessor(qm.base, SHORT, "VEC3", target=ARRAY_BUFFER, normalized=True, bounds=True, stride=8)
        tgt = [{"POSITION": out.accessor(qm.targets[j], SHORT, "VEC3", target=ARRAY_BUFFER, normalized=True,
                                         bounds=True, stride=8)} for j in range(k)]
        stored_weights = qm.weights
        if default_weights is not None:
            default_weights = np.asarray(default_weights, dtype=np.float64) * qm.weight_factor
        gltf["extensionsUsed"] = [QUANTIZATION_EXT]
        gltf["extensionsRequired"] = [QUANTIZATION_EXT]
    else:
        pos = out.accessor(base.astype(np.float32), FLOAT, "VEC3", target=ARRAY_BUFFER, bounds=True)
        stored_weights = weights
        tgt = [{"POSITION": out.accessor(targets[j], FLOAT, "VEC3", target=ARRAY_BUFFER, bounds=True)}
               for j in range(k)]
    attrs = {"POSITION": pos}
    if normals is not None:
        attrs["NORMAL"] = out.accessor(np.asarray(normals, dtype=np.float32), FLOAT, "VEC3", target=ARRAY_BUFFER)
    if uv is not None:
        if len(uv) != n:
            raise InputError(f"uv must have one row per vertex ({n}), got {np.shape(uv)}")
        attrs["TEXCOORD_0"] = out.accessor(texcoords(uv), FLOAT, "VEC2", target=ARRAY_BUFFER)
    itype = UNSIGNED_SHORT if n <= 65535 else UNSIGNED_INT
    indices = out.accessor(faces.ravel(), itype, "SCALAR", target=ELEMENT_ARRAY_BUFFER)
    t = len(weights)
    times = (np.arange(t + 1, dtype=np.float64) / fps).astype(np.float32)
    keyed = np.concatenate([stored_weights, stored_weights[-1:]], 0)  # hold the last frame one period
    t_acc = out.accessor(times, FLOAT, "SCALAR", bounds=True)
    if keyed.dtype == np.int16:  # int16 normalized weights (core glTF allows them for morph weights)
        w_acc = out.accessor(keyed.ravel(), SHORT, "SCALAR", normalized=True)
    else:
        w_acc = out.accessor(keyed.ravel(), FLOAT, "SCALAR")
    gltf |= {
        "scene": 0,
        "scenes": [{"nodes": [0]} | ({"extras": scene_extras} if scene_extras else {})],
        "nodes": [node],
        "meshes": [{"name": name,
                    "weights": [0.0] * k if default_weights is None else [float(x) for x in default_weights],
                    "primitives": [{"attributes": attrs, "indices": indices, "mode": 4, "targets": tgt}],
                    "extras": {"targetNames": list(target_names)} | (mesh_extras or {})}],
        "animations": [{"name": animation_name,
                        "channels": [{"sampler": 0, "target": {"node": 0, "path": "weights"}}],
                        "samplers": [{"input": t_acc, "output": w_acc, "interpolation": "LINEAR"}]}],
        "buffers": [{"byteLength": out.length}],
    }
    return write_glb_file(path, gltf, out.blocks, out.length)


@dataclass
class MorphGlb:
    """A single-mesh morph ``.glb`` read back, in metres (node translation/scale applied)."""

    gltf: dict
    base: np.ndarray  # (N, 3)
    faces: np.ndarray  # (F, 3)
    targets: np.ndarray  # (K, N, 3) deltas
    times: np.ndarray  # (keys,) seconds
    weights: np.ndarray  # (keys, K)

    @property
    def target_names(self) -> list[str]:
        return list(self.gltf["meshes"][0].get("extras", {}).get("targetNames", []))

    def rest(self) -> np.ndarray:
        """The mesh at its rest weights (``mesh.weights``), metres."""
        w = np.asarray(self.gltf["meshes"][0].get("weights", [0.0] * len(self.targets)), dtype=np.float64)
        return self.base + np.einsum("k,knc->nc", w, self.targets)

    def frames(self, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Vertices at keys ``start:stop`` (metres), ``base + weights @ targets``."""
        w = self.weights[start:stop].astype(np.float64)
        flat = self.targets.reshape(len(self.targets), -1).astype(np.float64)
        return self.base[None] + (w @ flat).reshape(len(w), -1, 3)


def read_morph_glb(path: str | os.PathLike) -> MorphGlb:
    """Read a file written by :func:`write_morph_glb` (or any single-mesh morph ``.glb`` with one animation)."""
    gltf, binary = read_glb_chunks(path)
    node = gltf["nodes"][gltf["scenes"][gltf.get("scene", 0)]["nodes"][0]]
    prim = gltf["meshes"][node["mesh"]]["primitives"][0]
    scale = np.asarray(node.get("scale", [1.0, 1.0, 1.0]))
    shift = np.asarray(node.get("translation", [0.0, 0.0, 0.0]))
    base = accessor_array(gltf, binary, prim["attributes"]["POSITION"]).astype(np.float64) * scale + shift
    targets = np.stack([accessor_array(gltf, binary, t["POSITION"]).astype(np.float64) * scale
                        for t in prim["targets"]])
    sampler = gltf["animations"][0]["samplers"][0]
    times = accessor_array(gltf, binary, sampler["input"])
    weights = accessor_array(gltf, binary, sampler["output"]).reshape(len(times), len(targets))
    faces = accessor_array(gltf, binary, prim["indices"]).astype(np.int64).reshape(-1, 3)
    return MorphGlb(gltf, base, faces, targets, times, weights)
