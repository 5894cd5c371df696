"""Retarget ARKit weights onto a user's character: add a weights animation to its glTF, touch nothing else.

A character (``.glb``, or ``.gltf`` with one buffer) whose meshes carry morph targets named for ARKit is
animated by the ``(T, 52)`` weights (Apple's order, :data:`~facemotion_runtime.arkit_names.ARKIT_NAMES`):

* Target names come from ``mesh.extras.targetNames`` (the usual convention; ``primitives[0].extras``
  as a fallback). They are matched case-insensitively, ignoring ``_``/``-``/``.``/spaces, namespace
  prefixes (``blendShape1.``, ``Face:``, ``ARKit_``) and the side spellings ``Left``/``_L``/``.L``/``_l``
  (so ``eyeBlinkLeft``, ``EyeBlink_L``, ``blendShape1.eyeBlink_L`` all mean ``eyeBlinkLeft``; Ready Player
  Me uses the ARKit names as they are). A half of a bilateral shape (``browInnerUp_L``, ``cheekPuff_R``)
  follows the bilateral weight; a bilateral target of a split pair (``mouthSmile``) follows the mean
  of the two sides.
* Any number of meshes, any topology: each mesh gets its own sampler driving the subset it has, with
  one channel per node that instances it. Targets with no ARKit match keep their default weight (the
  node's ``weights``, else the mesh's, else 0).
* The animation keys ``t = i / fps`` and holds the last frame one frame period (it lasts ``T / fps``).
* Everything else stays as it was: the new bufferViews, accessors and the animation are appended after
  the existing ones (no index changes), the BIN chunk's existing bytes are kept byte for byte and the
  new data follows them; only ``buffers[0].byteLength`` grows.

:func:`retarget_glb` writes the file atomically and returns a :class:`RetargetReport`: the ARKit names
no target takes and the targets nothing drives.
"""

from __future__ import annotations

import base64
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .arkit_files import check_weights
from .arkit_names import ARKIT_NAMES
from .errors import InputError
from .glb_io import FLOAT, BinBuilder, read_glb_chunks, write_glb_file

_SIDE = re.compile(r"(?:[_.\-\s](?P<sep>l|r|left|right)|(?P<camel>Left|Right|(?<=[a-z])[LR]))$", re.IGNORECASE)
_NAMESPACE = re.compile(r"[.:|/\\]")
_SIDES = {"l": "left", "left": "left", "r": "right", "right": "right"}
_NOT_BILATERAL = {"mouth", "jaw"}  # mouthLeft/jawLeft are shapes of their own, not halves of one


def arkit_key(name: str) -> tuple[str, str | None]:
    """``(base, side)`` of a target name: lower-case letters and digits, side ``left``/``right``/None."""
    parts = _NAMESPACE.split(name.strip())
    tail = parts[-1]
    if len(parts) > 1 and tail.lower() in _SIDES:  # "eyeBlink.L": the side, not a namespace
        tail = parts[-2] + "_" + tail
    side = None
    m = _SIDE.search(tail)
    if m:
        token = (m.group("sep") or m.group("camel")).lower()
        if m.group("camel") is not None and len(token) == 1 and not m.group("camel").isupper():
            token = ""
        if token in _SIDES:
            side, tail = _SIDES[token], tail[:m.start()]
    base = re.sub(r"[^a-z0-9]", "", tail.lower())
    if base.startswith("arkit") and len(base) > 5:
        base = base[5:]
    return base, side


_TABLE: dict[tuple[str, str | None], int] = {arkit_key(n): i for i, n in enumerate(ARKIT_NAMES)}
assert len(_TABLE) == len(ARKIT_NAMES), "ARKit names must have distinct keys"


def match_target(name: str) -> tuple[int, ...]:
    """The ARKit indices whose (mean) weight drives a target named ``name``; ``()`` when none."""
    base, side = arkit_key(name)
    if (base, side) in _TABLE:
        return (_TABLE[(base, side)],)
    if side is not None and (base, None) in _TABLE:  # a half of a bilateral shape
        return (_TABLE[(base, None)],)
    if side is None and base not in _NOT_BILATERAL and (base, "left") in _TABLE and (base, "right") in _TABLE:
        return (_TABLE[(base, "left")], _TABLE[(base, "right")])
    return ()


@dataclass
class MeshDrive:
    """How one mesh of the character is driven."""

    mesh: int
    name: str
    nodes: list[int]
    driven: dict[str, list[str]] = field(default_factory=dict)  # target name -> ARKit names (mean)
    undriven: list[str] = field(default_factory=list)


@dataclass
class RetargetReport:
    """What :func:`retarget_glb` wrote and matched."""

    path: Path
    frames: int
    fps: float
    animation: int  # index of the new animation
    meshes: list[MeshDrive]
    missing: list[str]  # ARKit names no target takes
    undriven: list[tuple[str, str]]  # (mesh name, target name) with no ARKit match

    @property
    def duration(self) -> float:
        return self.frames / self.fps

    def summary(self) -> str:
        driven = sum(len(m.driven) for m in self.meshes)
        lines = [f"wrote {self.path}: animation {self.animation}, {self.frames} frames at {self.fps:g} fps "
                 f"({self.duration:.2f} s), {driven} targets driven on {sum(bool(m.driven) for m in self.meshes)} "
                 f"mesh(es)"]
        if self.missing:
            lines.append(f"ARKit shapes with no target ({len(self.missing)}): {', '.join(self.missing)}")
        if self.undriven:
            lines.append(f"targets not driven ({len(self.undriven)}): "
                         + ", ".join(f"{m}/{t}" for m, t in self.undriven))
        return "\n".join(lines)


def _target_names(mesh: dict, count: int) -> list[str]:
    names = mesh.get("extras", {}).get("targetNames")
    if not isinstance(names, list):
        names = (mesh.get("primitives") or [{}])[0].get("extras", {}).get("targetNames")
    if not isinstance(names, list) or len(names) != count:
        return [f"target_{j}" for j in range(count)]  # unnamed targets cannot be matched
    return [str(n) for n in names]


def _read_character(path: Path) -> tuple[dict, bytes]:
    if path.suffix.lower() != ".gltf":
        gltf, binary = read_glb_chunks(path)
        buffers = gltf.get("buffers", [])
        if buffers and "uri" in buffers[0]:
            raise InputError(f"{path}: its first buffer is an external file; pack the character as a "
                             "self-contained .glb")
        return gltf, binary[:buffers[0]["byteLength"]] if buffers else b""
    try:
        gltf = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise InputError(f"cannot read {path} as glTF JSON ({exc}); give a .glb or .gltf file") from None
    buffers = gltf.get("buffers", [])
    if len(buffers) > 1:
        raise InputError(f"{path} has {len(buffers)} buffers; pack it as a single-buffer .glb first")
    if not buffers:
        return gltf, b""
    uri = buffers[0].get("uri", "")
    try:
        if uri.startswith("data:"):
            data = base64.b64decode(uri.split(",", 1)[1])
        else:
            data = (path.parent / uri).read_bytes()
    except (OSError, ValueError, IndexError) as exc:
        raise InputError(f"cannot read the buffer '{uri[:60]}' of {path} ({exc}); pack it as a .glb") from None
    del buffers[0]["uri"]
    return gltf, data[:buffers[0]["byteLength"]]


def retarget_glb(character_path: str | os.PathLike, weights, fps: float, out_path: str | os.PathLike, *,
                 name: str = "facemotion") -> RetargetReport:
    """Add an animation playing ARKit ``weights`` (T, 52) at ``fps`` to a character; write ``out_path`` (.glb)."""
    w = check_weights(weights)
    if not fps > 0:
        raise InputError(f"fps must be > 0, got {fps}")
    character_path, out_path = Path(character_path), Path(out_path)
    gltf, binary = _read_character(character_path)
    meshes = gltf.get("meshes", [])
    drives: list[MeshDrive] = []
    columns: list[tuple[MeshDrive, np.ndarray]] = []
    drive_mask: list[np.ndarray] = []
    used: set[int] = set()
    t = len(w)
    for m, mesh in enumerate(meshes):
        count = len((mesh.get("primitives") or [{}])[0].get("targets", []))
        if count == 0:
            continue
        names = _target_names(mesh, count)
        nodes = [i for i, node in enumerate(gltf.get("nodes", [])) if node.get("mesh") == m]
        drive = MeshDrive(m, str(mesh.get("name", f"mesh_{m}")), nodes)
        defaults = np.asarray(mesh.get("weights", [0.0] * count), dtype=np.float32)
        out = np.repeat(defaults[None], t, 0)
        for j, target in enumerate(names):
            idx = match_target(target)
            if not idx:
                drive.undriven.append(target)
                continue
            drive.driven[target] = [ARKIT_NAMES[i] for i in idx]
            out[:, j] = w[:, list(idx)].mean(1)
            used.update(idx)
        drives.append(drive)
        if drive.driven and nodes:
            columns.append((drive, out))
            drive_mask.append(np.array([bool(match_target(n)) for n in names]))
    if not columns:
        found = ", ".join(f"{d.name}: {d.undriven[:3]}" for d in drives) or "no morph targets at all"
        raise InputError(f"{character_path} has no morph targets named for ARKit ({found}); name the "
                         "character's shape keys after the 52 ARKit blendshapes (e.g. eyeBlinkLeft, jawOpen)")
    builder = BinBuilder(gltf, start=len(binary))
    times = (np.arange(t + 1, dtype=np.float64) / fps).astype(np.float32)
    t_acc = builder.accessor(times, FLOAT, "SCALAR", bounds=True)
    samplers, channels = [], []
    for (drive, out), driven in zip(columns, drive_mask):
        groups: dict[tuple, list[int]] = {}  # nodes with their own default weights get their own sampler
        for n in drive.nodes:
            own = gltf["nodes"][n].get("weights")
            groups.setdefault(tuple(own) if own is not None and len(own) == out.shape[1] else (), []).append(n)
        for own, nodes in groups.items():
            played = out.copy()
            if own:
                played[:, ~driven] = np.asarray(own, dtype=np.float32)[~driven]
            keyed = np.concatenate([played, played[-1:]], 0)  # hold the last frame one frame period
            samplers.append({"input": t_acc, "output": builder.accessor(keyed.ravel(), FLOAT, "SCALAR"),
                             "interpolation": "LINEAR"})
            channels += [{"sampler": len(samplers) - 1, "target": {"node": n, "path": "weights"}} for n in nodes]
    animations = gltf.setdefault("animations", [])
    animations.append({"name": name, "channels": channels, "samplers": samplers})
    if not gltf.get("buffers"):
        gltf["buffers"] = [{}]
    write_glb_file(out_path, gltf, [binary] + builder.blocks, builder.length)
    missing = [n for i, n in enumerate(ARKIT_NAMES) if i not in used]
    undriven = [(d.name, target) for d in drives for target in d.undriven]
    return RetargetReport(out_path, t, float(fps), len(animations) - 1, drives, missing, undriven)
