"""A test character ``.glb`` like a user's avatar: several meshes with ARKit-named morph targets, a texture,
a skin and an animation of its own.

* ``head``: a face (an ICT-FaceKit identity, or the procedural rig) with the rig's 53 ARKit shapes as morph
  targets, named Maya-style (``blendShape1.eyeBlink_L``), one extra target that is not ARKit
  (``blendShape1.customSneer``), UVs, a textured material and a two-joint skin.
* ``teeth``: a small box with three targets named in other spellings (``JawOpen``, ``Mouth_Close``) and
  one that is no ARKit name (``bulge``).
* ``eyes``: a box with ``EyeLookUpLeft`` and ``eyeLookUpRight`` instanced by two nodes.
* an animation ``idle`` rotating the jaw joint.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np
from facemotion_runtime.glb_io import (
    ARRAY_BUFFER,
    ELEMENT_ARRAY_BUFFER,
    FLOAT,
    UNSIGNED_BYTE,
    UNSIGNED_INT,
    UNSIGNED_SHORT,
    BinBuilder,
    write_glb_file,
)


def png_bytes(width: int = 4, height: int = 4) -> bytes:
    """A small valid RGB PNG (a colour ramp)."""
    rows = b"".join(b"\0" + bytes(v for x in range(width) for v in (x * 60 % 256, y * 60 % 256, 128))
                    for y in range(height))

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(rows)) + chunk(b"IEND", b"")


def _box(centre, size) -> tuple[np.ndarray, np.ndarray]:
    c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return np.asarray(centre) + c * np.asarray(size) / 2, faces


def _primitive(b: BinBuilder, verts: np.ndarray, faces: np.ndarray, targets: np.ndarray, extra: dict) -> dict:
    attrs = {"POSITION": b.accessor(verts.astype(np.float32), FLOAT, "VEC3", target=ARRAY_BUFFER, bounds=True)}
    attrs |= extra
    itype = UNSIGNED_SHORT if len(verts) <= 65535 else UNSIGNED_INT
    return {"attributes": attrs, "indices": b.accessor(faces.ravel(), itype, "SCALAR", target=ELEMENT_ARRAY_BUFFER),
            "targets": [{"POSITION": b.accessor(t.astype(np.float32), FLOAT, "VEC3", target=ARRAY_BUFFER,
                                                bounds=True)} for t in targets]}


def build_character(path: Path, neutral_mm: np.ndarray, faces: np.ndarray, shape_names: list[str],
                    shape_deltas_mm: np.ndarray) -> Path:
    """Write the test character (see the module notes) to ``path``; coordinates in metres."""
    gltf: dict = {"asset": {"version": "2.0", "generator": "facemotion tests"}}
    b = BinBuilder(gltf)
    head = neutral_mm * 1e-3
    lo, hi = head.min(0), head.max(0)
    uv = ((head[:, :2] - lo[:2]) / (hi[:2] - lo[:2])).astype(np.float32)
    jaw = (head[:, 1] < (lo[1] + hi[1]) / 2).astype(np.float64)  # lower half follows the jaw joint
    joints = np.zeros((len(head), 4), np.uint8)
    joints[:, 1] = jaw > 0  # a joint with zero weight must be 0
    weights = np.zeros((len(head), 4), np.float32)
    weights[:, 0], weights[:, 1] = 1.0 - 0.5 * jaw, 0.5 * jaw
    extra = {"TEXCOORD_0": b.accessor(uv, FLOAT, "VEC2", target=ARRAY_BUFFER),
             "JOINTS_0": b.accessor(joints, UNSIGNED_BYTE, "VEC4", target=ARRAY_BUFFER),
             "WEIGHTS_0": b.accessor(weights, FLOAT, "VEC4", target=ARRAY_BUFFER)}
    custom = shape_deltas_mm[0] * 0.5 + shape_deltas_mm[-1] * 0.5
    head_targets = np.concatenate([shape_deltas_mm, custom[None]], 0) * 1e-3
    head_prim = _primitive(b, head, faces, head_targets, extra) | {"material": 0}
    head_names = [f"blendShape1.{n}" for n in shape_names] + ["blendShape1.customSneer"]
    tv, tf = _box([0.0, lo[1] + 0.3 * (hi[1] - lo[1]), hi[2] - 0.01], [0.03, 0.01, 0.01])
    teeth_t = np.stack([np.tile([0.0, -0.01, 0.0], (8, 1)), np.tile([0.0, 0.004, 0.0], (8, 1)),
                        tv - tv.mean(0)]) * np.array([1, 1, 0.2])
    ev, ef = _box([0.0, 0.0, 0.0], [0.012, 0.012, 0.012])
    eyes_t = np.stack([np.tile([0.0, 0.002, 0.0], (8, 1)), np.tile([0.0, 0.0025, 0.0], (8, 1))])
    ibm = np.stack([np.eye(4), np.eye(4)]).astype(np.float32)
    ibm[1, 3, 1] = -float(lo[1] + 0.5 * (hi[1] - lo[1]))  # glTF is column-major: elements 12-14 translate
    img_view = b.view(png_bytes())
    gltf |= {
        "scene": 0,
        "scenes": [{"name": "character", "nodes": [0, 1, 2, 3, 4]}],
        "nodes": [
            {"name": "head", "mesh": 0, "skin": 0},
            {"name": "teeth", "mesh": 1, "translation": [0.0, 0.0, 0.001]},
            {"name": "eye_L", "mesh": 2, "translation": [0.03, 0.04, 0.08]},
            {"name": "eye_R", "mesh": 2, "translation": [-0.03, 0.04, 0.08]},
            {"name": "root_joint", "children": [5]},
            {"name": "jaw_joint", "translation": [0.0, float(lo[1] + 0.5 * (hi[1] - lo[1])), 0.0]},
        ],
        "skins": [{"name": "face_skin", "joints": [4, 5], "skeleton": 4,
                   "inverseBindMatrices": b.accessor(ibm.reshape(-1), FLOAT, "MAT4")}],
        "meshes": [
            {"name": "head", "primitives": [head_prim], "weights": [0.0] * len(head_names),
             "extras": {"targetNames": head_names}},
            {"name": "teeth", "primitives": [_primitive(b, tv, tf, teeth_t, {}) | {"material": 1}],
             "extras": {"targetNames": ["JawOpen", "Mouth_Close", "bulge"]}, "weights": [0.0, 0.0, 0.25]},
            {"name": "eyes", "primitives": [_primitive(b, ev, ef, eyes_t, {}) | {"material": 1}],
             "extras": {"targetNames": ["EyeLookUpLeft", "eyeLookUpRight"]}},
        ],
        "materials": [{"name": "skin", "pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                                "metallicFactor": 0.0}},
                      {"name": "enamel", "pbrMetallicRoughness": {"baseColorFactor": [1, 1, 0.9, 1]}}],
        "textures": [{"sampler": 0, "source": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497}],
        "images": [{"name": "skin_albedo", "bufferView": img_view, "mimeType": "image/png"}],
    }
    times = np.array([0.0, 1.0], np.float32)
    rot = np.array([[0, 0, 0, 1], [0.0998, 0, 0, 0.995]], np.float32)
    rot /= np.linalg.norm(rot, axis=1, keepdims=True)
    t_in = b.accessor(times, FLOAT, "SCALAR", bounds=True)
    gltf["animations"] = [{"name": "idle", "channels": [{"sampler": 0, "target": {"node": 5, "path": "rotation"}}],
                           "samplers": [{"input": t_in, "output": b.accessor(rot, FLOAT, "VEC4")}]}]
    gltf["buffers"] = [{"byteLength": b.length}]
    return write_glb_file(path, gltf, b.blocks, b.length)
