"""Read back a binary glTF written by :mod:`facemotion_runtime.gltf` (tests, tools): numpy arrays, metres."""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import InputError
from .gltf import _BIN_CHUNK, _FLOAT, _GLB_MAGIC, _JSON_CHUNK, _U16, _U32


@dataclass
class GlbContents:
    """A ``.glb`` written by this module, read back: metres, as stored."""

    gltf: dict
    base: np.ndarray  # (N, 3)
    faces: np.ndarray  # (F, 3)
    targets: np.ndarray  # (K, N, 3) POSITION deltas
    times: np.ndarray  # (K + 1,) seconds: the keyframes' times, then the end (frames / fps)
    weights: np.ndarray  # (K + 1, K) weights at each key time (the last holds the last keyframe)

    def frames(self) -> np.ndarray:
        """Vertices at each keyframe ``(K, N, 3)``: ``base + sum_j w_j target_j`` (metres).

        The final hold key, which repeats the last keyframe, is left out.
        """
        k = len(self.targets)
        return self.base + np.einsum("kj,jnc->knc", self.weights[:k], self.targets)


def read_glb(path: str | os.PathLike) -> GlbContents:
    """Parse a ``.glb`` written by :func:`write_glb` / :class:`GlbWriter` (single mesh and animation)."""
    data = Path(path).read_bytes()
    magic, version, total = struct.unpack_from("<III", data, 0)
    if magic != _GLB_MAGIC or version != 2 or total != len(data):
        raise InputError(f"{path} is not a glTF 2.0 binary file")
    jlen, jtype = struct.unpack_from("<II", data, 12)
    gltf = json.loads(data[20:20 + jlen])
    blen, btype = struct.unpack_from("<II", data, 20 + jlen)
    if jtype != _JSON_CHUNK or btype != _BIN_CHUNK:
        raise InputError(f"{path} has unexpected GLB chunks")
    buf = memoryview(data)[28 + jlen:28 + jlen + blen]
    dtypes = {_FLOAT: "<f4", _U16: "<u2", _U32: "<u4"}
    widths = {"SCALAR": 1, "VEC3": 3}

    def get(i: int) -> np.ndarray:
        acc = gltf["accessors"][i]
        bv = gltf["bufferViews"][acc["bufferView"]]
        a = np.frombuffer(buf, dtype=dtypes[acc["componentType"]], count=acc["count"] * widths[acc["type"]],
                          offset=bv.get("byteOffset", 0) + acc.get("byteOffset", 0))
        return a.reshape(acc["count"], -1) if acc["type"] != "SCALAR" else a

    prim = gltf["meshes"][0]["primitives"][0]
    sampler = gltf["animations"][0]["samplers"][0]
    targets = np.stack([get(t["POSITION"]) for t in prim["targets"]])
    times = get(sampler["input"])
    return GlbContents(gltf, get(prim["attributes"]["POSITION"]), get(prim["indices"]).reshape(-1, 3),
                       targets, times, get(sampler["output"]).reshape(len(times), len(targets)))
