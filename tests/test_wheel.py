"""The facemotion-runtime wheel: builds, installs into a fresh venv, runs without torch, ships no training code."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

CHECK = r"""
import sys, numpy as np
import facemotion_runtime as fr
from facemotion_runtime import srvf, sphere
from facemotion_runtime.motion import encode_motion, landmark_track
track = np.cumsum(np.random.default_rng(0).normal(size=(30, 68, 3)), axis=0)
assert np.abs(srvf.curve_from_srvf(srvf.srvf(track), track[0]) - track).max() < 1e-9
m = encode_motion(track)
assert np.abs(landmark_track(m, track[0]) - track).max() < 1e-9
assert abs(sphere.norm(m.unit) - 1) < 1e-12
assert "torch" not in sys.modules, "torch was imported"
assert "training" not in sys.modules and "export" not in sys.modules
print("OK", fr.__version__, fr.__file__)
"""


def _readme_sequence() -> str:
    import re

    first = re.search(r"```bash\n(.*?)\n```", (REPO / "README.md").read_text(), re.S).group(1)
    return re.search(r"--sequence (\S+)", first).group(1)


@pytest.mark.slow
def test_wheel_installs_and_runs_without_torch(tmp_path, capsys):
    dist = tmp_path / "dist"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(dist), str(REPO)], check=True)
    wheels = list(dist.glob("facemotion_runtime-*.whl"))
    assert len(wheels) == 1
    wheel = wheels[0]
    names = zipfile.ZipFile(wheel).namelist()
    with capsys.disabled():  # shown in the test log, not captured
        print(f"\nwheel {wheel.name}: {wheel.stat().st_size / 1e6:.2f} MB, {len(names)} files")
    assert any(n.startswith("facemotion_runtime/srvf.py") for n in names)
    assert not [n for n in names if n.startswith(("training/", "export/", "tests/", "benchmarks/"))]
    assert not [n for n in names if n.endswith(".py") and ("torch" in Path(n).stem)]
    # the page's JavaScript (web/: onnxruntime-web, three.js, the sources) stays out of the wheel
    assert not [n for n in names if n.startswith("web/") or "node_modules" in n
                or n.endswith((".js", ".mjs", ".wasm", ".html"))]
    assert "facemotion_runtime/web_site.py" in names  # the build command ships; its sources do not
    shipped = (REPO / "models" / "manifest.json").is_file()
    if shipped:
        assert "facemotion_runtime/default_models/manifest.json" in names
        assert "facemotion_runtime/default_models/LICENSE-ICT-FaceKit.txt" in names  # ICT-FaceKit's MIT notice
        assert "facemotion_runtime/default_models/rig.npz" in names
    assert wheel.stat().st_size < 20e6, "the wheel must stay under 20 MB"

    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=True)
    clean = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # the installed copy, not the repo's
    py = env_dir / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", str(wheel)], check=True, env=clean)
    out = subprocess.run([str(py), "-c", CHECK], check=True, capture_output=True, text=True, cwd=tmp_path, env=clean)
    assert out.stdout.startswith("OK")
    assert str(env_dir) in out.stdout  # the installed copy ran, not the repo's
    if shipped:  # the README's first command (without the [viz] preview) on the bundled ICT face
        cmd = [str(env_dir / "bin" / "facemotion"), "generate", "--sequence", _readme_sequence(), "--out",
               str(tmp_path / "out" / "animation.glb")]
        subprocess.run(cmd, check=True, capture_output=True, text=True, cwd=tmp_path, env=clean)
        assert (tmp_path / "out" / "animation.glb").stat().st_size > 10_000
        probe = ("from facemotion_runtime import FaceMotion; fm = FaceMotion.load(); "
                 "s = fm.generate(['neutral', 'happy'], frames=5); "
                 "print(len(fm.face.vertices), s.blendshapes.shape, fm.decoder.kind)")
        res = subprocess.run([str(py), "-c", probe], check=True, capture_output=True, text=True, cwd=tmp_path,
                             env=clean)
        import json

        meta = json.loads((REPO / "models" / "manifest.json").read_text())["files"]["decoder.onnx"]["metadata"]
        assert res.stdout.split()[0] == meta["num_vertices"] and "(5, 52)" in res.stdout
        # ARKit outputs and retarget from the installed CLI: the weights as a Live Link Face take and JSON,
        # the face as an ARKit .glb, and that .glb (52 named targets) retargeted as a character
        fm_cli = str(env_dir / "bin" / "facemotion")
        for out, extra in (("take.csv", []), ("take.json", []), ("face.glb", ["--format", "arkit-glb"])):
            subprocess.run([fm_cli, "generate", "--sequence", "neutral,happy,surprise,neutral", "--frames", "8",
                            "--out", str(tmp_path / out), *extra], check=True, capture_output=True, text=True,
                           cwd=tmp_path, env=clean)
        header = (tmp_path / "take.csv").read_text().splitlines()[0].split(",")
        assert header[:3] == ["Timecode", "BlendShapeCount", "EyeBlinkLeft"] and len(header) == 63
        res = subprocess.run([fm_cli, "retarget", "--character", str(tmp_path / "face.glb"), "--weights",
                              str(tmp_path / "take.json"), "--out", str(tmp_path / "animated.glb")],
                             capture_output=True, text=True, cwd=tmp_path, env=clean)
        assert res.returncode == 0, res.stderr
        assert (tmp_path / "animated.glb").stat().st_size > (tmp_path / "face.glb").stat().st_size
    freeze = subprocess.run([str(py), "-m", "pip", "freeze"], check=True, capture_output=True, text=True,
                            env=clean).stdout
    assert "torch" not in freeze.lower() and "scipy" not in freeze.lower()
