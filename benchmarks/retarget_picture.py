"""Picture of a retargeted character: ``python -m benchmarks.retarget_picture [--out docs/img/retarget_frames.png]``.

Builds the test character of ``tests/_character.py`` from an ICT-FaceKit identity that is not the default
face (identity 7, with the rig's 53 ARKit shapes as Maya-style morph targets; the procedural rig when
``../shared`` is absent), retargets a hand-set ARKit weight clip onto it with
:func:`facemotion_runtime.retarget.retarget_glb`, then **reads the written file back** and renders the
head mesh at a few key times (``base + sum_j w_j(t) target_j`` from the file's own animation data).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from facemotion_runtime import preview
from facemotion_runtime.arkit_names import ARKIT_INDEX
from facemotion_runtime.glb_io import accessor_array, read_glb_chunks
from facemotion_runtime.retarget import retarget_glb

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "img" / "retarget_frames.png"
POSES = {  # hand-set ARKit weights, one key pose each
    "neutral": {},
    "smile": {"mouthSmileLeft": 0.9, "mouthSmileRight": 0.9, "cheekSquintLeft": 0.5, "cheekSquintRight": 0.5},
    "jawOpen": {"jawOpen": 0.8, "mouthFunnel": 0.2},
    "blink + brows": {"eyeBlinkLeft": 1.0, "eyeBlinkRight": 1.0, "browInnerUp": 0.9},
    "sneer left": {"noseSneerLeft": 0.9, "mouthUpperUpLeft": 0.6, "browDownLeft": 0.7},
}


def clip(frames_per_pose: int = 10) -> tuple[np.ndarray, list[str]]:
    """Weights (T, 52) moving linearly from pose to pose, and the pose name at each key."""
    keys = []
    for pose in POSES.values():
        w = np.zeros(52, np.float32)
        for name, value in pose.items():
            w[ARKIT_INDEX[name]] = value
        keys.append(w)
    keys.append(keys[0])
    a = np.linspace(0, 1, frames_per_pose, endpoint=False)[:, None]
    weights = np.concatenate([(1 - a) * k0 + a * k1 for k0, k1 in zip(keys[:-1], keys[1:])] + [keys[-1][None]])
    return weights.astype(np.float32), list(POSES)


def _character(tmp: Path) -> Path:
    sys.path.insert(0, str(ROOT / "tests"))
    from _character import build_character

    try:
        from training.data.rig_files import load_ict_rig

        rig = load_ict_rig()
        neutral = rig.neutral + rig.identity_basis[7]
    except Exception:  # noqa: BLE001 - no ../shared: the procedural rig
        from training.data.procedural import make_rig

        rig = make_rig()
        neutral = rig.neutral + rig.identity_basis[3]
    return build_character(tmp / "avatar.glb", neutral, rig.faces, rig.shape_names, rig.shape_deltas)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    weights, names = clip()
    with tempfile.TemporaryDirectory() as tmp:
        report = retarget_glb(_character(Path(tmp)), weights, 30.0, Path(tmp) / "animated.glb")
        gltf, binary = read_glb_chunks(report.path)
    prim = gltf["meshes"][0]["primitives"][0]
    base = accessor_array(gltf, binary, prim["attributes"]["POSITION"]).astype(np.float64)
    targets = np.stack([accessor_array(gltf, binary, t["POSITION"]) for t in prim["targets"]]).astype(np.float64)
    faces = accessor_array(gltf, binary, prim["indices"]).reshape(-1, 3)
    anim = gltf["animations"][report.animation]
    sampler = anim["samplers"][next(c["sampler"] for c in anim["channels"] if c["target"]["node"] == 0)]
    keyed = accessor_array(gltf, binary, sampler["output"]).reshape(-1, len(targets))
    picks = np.arange(len(names)) * 10  # the key pose frames
    frames = base[None] + np.einsum("tk,knc->tnc", keyed[picks], targets)
    preview.contact_sheet(frames * 1e3, faces, args.out, cols=len(picks), step=1, labels=names)
    print(report.summary())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
