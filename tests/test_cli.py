"""The ``facemotion`` CLI, run as a subprocess on stand-in models: outputs, exit codes, one-line errors."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _standins import LABELS, cached_models
from facemotion_runtime import Sequence
from facemotion_runtime.mesh_io import read_mesh

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    return cached_models(tmp_path_factory)


def fm(*args, cwd=None) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "runtime"), str(REPO), env.get("PYTHONPATH", "")])
    return subprocess.run([sys.executable, "-m", "facemotion_runtime", *map(str, args)], capture_output=True,
                          text=True, env=env, cwd=cwd, timeout=120)


def assert_user_error(res: subprocess.CompletedProcess, *needles: str) -> None:
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("facemotion: error: "), res.stderr
    assert "Traceback" not in res.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_labels_and_info(models):
    res = fm("labels", "--models", models)
    assert res.returncode == 0 and res.stdout.split() == LABELS
    res = fm("info", "--models", models)
    assert res.returncode == 0, res.stderr
    assert res.stdout.count(" ok") == 3 and "162 vertices" in res.stdout and "13 labels" in res.stdout


def test_generate_npz_and_frames(models, tmp_path):
    out = tmp_path / "a.npz"
    res = fm("generate", "--models", models, "--sequence", "neutral,bareteeth,eyebrow", "--seed", 3,
             "--frames", 10, "--fps", 25, "--threads", 1, "--out", out)
    assert res.returncode == 0, res.stderr
    seq = Sequence.load(out)
    assert seq.num_frames == 19 and seq.fps == 25 and seq.labels[-1] == "eyebrow"
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--frames", 4, "--format",
             "ply", "--out", tmp_path / "frames")
    assert res.returncode == 0, res.stderr
    assert len(list((tmp_path / "frames").glob("frame_*.ply"))) == 4


def test_generate_glb_with_preview(models, tmp_path):
    pytest.importorskip("PIL")
    res = fm("generate", "--models", models, "--sequence", "neutral,high_smile", "--frames", 4,
             "--out", tmp_path / "a.glb", "--preview", tmp_path / "p.png")
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "a.glb").read_bytes()[:4] == b"glTF"
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_gif_preview_plays_in_real_time(models, tmp_path):
    from PIL import Image

    res = fm("generate", "--models", models, "--sequence", "neutral,high_smile,neutral", "--frames", 9,
             "--fps", 30, "--out", tmp_path / "a.npz", "--preview", tmp_path / "p.gif")
    assert res.returncode == 0, res.stderr
    gif = Image.open(tmp_path / "p.gif")
    assert gif.n_frames == 9  # 17 frames at 30 fps, every 2nd frame at 15 fps
    assert abs(gif.n_frames * gif.info["duration"] / 1000 - 17 / 30) < 0.05


def test_unknown_label_lists_valid_ones(models, tmp_path):
    res = fm("generate", "--models", models, "--sequence", "neutral,smirk", "--out", tmp_path / "a.npz")
    assert_user_error(res, "unknown label 'smirk'", "valid labels: " + ", ".join(LABELS))
    assert not list(tmp_path.iterdir())


def test_wrong_vertex_count_and_nan_mesh(models, tmp_path):
    face = read_mesh(models / "face.ply")
    small = tmp_path / "small.obj"
    small.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    res = fm("generate", "--models", models, "--sequence", "neutral,eyebrow", "--mesh", small,
             "--out", tmp_path / "o.npz")
    assert_user_error(res, "has 3 vertices but the model expects 162")
    lines = [f"v {x} {y} {z}" for x, y, z in face.vertices]
    lines[5] = "v nan 0 0"
    nan_mesh = tmp_path / "nan.obj"
    nan_mesh.write_text("\n".join(lines + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in face.faces]) + "\n")
    res = fm("generate", "--models", models, "--sequence", "neutral,eyebrow", "--mesh", nan_mesh,
             "--out", tmp_path / "o.npz")
    assert_user_error(res, "NaN")
    assert not (tmp_path / "o.npz").exists()


@pytest.mark.parametrize("damage", ["missing", "tampered"])
def test_missing_or_tampered_model(models, tmp_path, damage):
    broken = shutil.copytree(models, tmp_path / "models")
    if damage == "missing":
        (broken / "generator.onnx").unlink()
    else:
        data = bytearray((broken / "generator.onnx").read_bytes())
        data[100] ^= 0x01
        (broken / "generator.onnx").write_bytes(bytes(data))
    for cmd in (["labels"], ["generate", "--sequence", "neutral,eyebrow", "--out", tmp_path / "o.npz"]):
        assert_user_error(fm(*cmd, "--models", broken), "generator.onnx")
    res = fm("info", "--models", broken)
    assert res.returncode == 2 and ("missing" if damage == "missing" else "modified") in res.stdout


def test_unwritable_output_leaves_nothing(models, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    res = fm("generate", "--models", models, "--sequence", "neutral,eyebrow", "--out", blocker / "o.npz")
    assert_user_error(res, "cannot create output folder")
    existing = tmp_path / "keep.npz"
    existing.write_bytes(b"old")
    res = fm("generate", "--models", models, "--sequence", "neutral,eyebrow", "--out", existing,
             "--preview", tmp_path / "p.bmp")
    assert_user_error(res, ".gif", ".png")
    assert existing.read_bytes() == b"old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "keep.npz"]


def test_transfer_from_npz_and_folder(models, tmp_path):
    gen = tmp_path / "src.npz"
    assert fm("generate", "--models", models, "--sequence", "neutral,bareteeth", "--frames", 6,
              "--out", gen).returncode == 0
    seq = Sequence.load(gen)
    track = tmp_path / "track.npz"
    np.savez(track, landmarks=seq.landmarks / 1000.0)
    res = fm("transfer", "--models", models, "--source", track, "--source-units", "m", "--out", tmp_path / "t.npz")
    assert res.returncode == 0, res.stderr
    assert Sequence.load(tmp_path / "t.npz").num_frames == 6
    seq.save(tmp_path / "srcframes", format="obj")
    res = fm("transfer", "--models", models, "--source", tmp_path / "srcframes", "--out", tmp_path / "t2.npz")
    assert res.returncode == 0, res.stderr
    bad = tmp_path / "bad.npz"
    np.savez(bad, landmarks=np.full((3, 68, 3), np.nan))
    assert_user_error(fm("transfer", "--models", models, "--source", bad, "--out", tmp_path / "t3.npz"), "NaN")
    assert_user_error(fm("transfer", "--models", models, "--source", tmp_path / "none.npz",
                         "--out", tmp_path / "t3.npz"), "does not exist")


def test_runtime_never_imports_torch_scipy_training_or_export(models):
    """The runtime works with torch, scipy, training and export made unimportable (a bare wheel install)."""
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('torch', 'scipy', 'training', 'export'):\n"
            "            raise ImportError('blocked ' + name)\n"
            "sys.meta_path.insert(0, Block())\n"
            "from facemotion_runtime import FaceMotion\n"
            "fm = FaceMotion.load(sys.argv[1])\n"
            "seq = fm.generate(['neutral', 'eyebrow'], frames=4)\n"
            "fm.transfer(seq.landmarks)\n"
            "seq.save(sys.argv[2])\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "runtime"), str(REPO)])
    out = Path(models).parent / "blocked.npz"
    res = subprocess.run([sys.executable, "-c", code, str(models), str(out)], capture_output=True, text=True,
                         env=env, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert Sequence.load(out).num_frames == 4
