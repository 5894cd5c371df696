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


@pytest.fixture(scope="module")
def expected(models):
    """What the API generates for the CLI runs below (seed 0, the default)."""
    from facemotion_runtime import FaceMotion

    return FaceMotion.load(models, threads=1).generate(["neutral", "high_smile"], seed=0, frames=4)


@pytest.mark.parametrize("preview", [None, "p.png"])
def test_generate_glb_streams_with_or_without_preview(models, tmp_path, expected, preview):
    """Both routes stream to the .glb, which reads back to the API's frames; the preview is a real sheet."""
    from facemotion_runtime.gltf_read import read_glb

    extra = [] if preview is None else ["--preview", tmp_path / preview]
    res = fm("generate", "--models", models, "--sequence", "neutral,high_smile", "--frames", 4,
             "--out", tmp_path / "a.glb", *extra)
    assert res.returncode == 0, res.stderr
    g = read_glb(tmp_path / "a.glb")
    assert len(g.times) == 5 and len(g.targets) <= 4  # the compact basis: at most one target per frame
    np.testing.assert_allclose(g.frames() * 1000.0, expected.vertices, atol=0.05)
    np.testing.assert_allclose(g.rest() * 1000.0, read_mesh(models / "face.ply").vertices, atol=0.05)
    assert g.times[-1] == pytest.approx(4 / 30.0)  # the animation lasts frames / fps
    assert g.gltf["scenes"][0]["extras"]["labels"] == expected.labels
    if preview is not None:
        from PIL import Image

        sheet = Image.open(tmp_path / preview)
        assert sheet.format == "PNG" and sheet.size == (4 * 256, 256 + 18)  # 4 labelled tiles in a row
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["a.glb"] + ([preview] if preview else []))


def test_gif_preview_plays_in_real_time(models, tmp_path):
    from PIL import Image

    res = fm("generate", "--models", models, "--sequence", "neutral,high_smile,neutral", "--frames", 9,
             "--fps", 30, "--out", tmp_path / "a.npz", "--preview", tmp_path / "p.gif")
    assert res.returncode == 0, res.stderr
    gif = Image.open(tmp_path / "p.gif")
    assert gif.n_frames == 9  # 17 frames at 30 fps, every 2nd frame at 15 fps
    assert abs(gif.n_frames * gif.info["duration"] / 1000 - 17 / 30) < 0.05
    assert Sequence.load(tmp_path / "a.npz").num_frames == 17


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
    res = fm("transfer", "--models", models, "--source", tmp_path / "srcframes", "--out", tmp_path / "t2.glb")
    assert res.returncode == 0, res.stderr
    from facemotion_runtime.gltf_read import read_glb

    back = read_glb(tmp_path / "t2.glb").frames() * 1000.0
    np.testing.assert_allclose(back, Sequence.load(tmp_path / "t.npz").vertices, atol=1e-2)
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


# ----------------------------------------------------------------------------- output targets (issue 11)
def test_folder_output_keeps_user_files_unless_overwrite(models, tmp_path):
    """D10: `--out d` deleted d/keep.txt, d/sub and a sibling .d.old, with exit 0."""
    d = tmp_path / "d"
    (d / "sub").mkdir(parents=True)
    (d / "keep.txt").write_text("x")
    (tmp_path / ".d.old").mkdir()
    args = ("generate", "--models", models, "--sequence", "neutral,mouth_open", "--frames", 3, "--out", d)
    assert_user_error(fm(*args), "not a facemotion frame folder", "keep.txt", "--overwrite")
    assert (d / "keep.txt").read_text() == "x" and (d / "sub").is_dir() and (tmp_path / ".d.old").is_dir()
    res = fm(*args, "--overwrite")
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in d.glob("frame_*")) == ["frame_00000.obj", "frame_00001.obj", "frame_00002.obj"]
    assert not (d / "keep.txt").exists() and (tmp_path / ".d.old").is_dir()
    assert fm(*args).returncode == 0  # our own output is replaced without asking


def test_folder_output_onto_a_file_leaves_it(models, tmp_path):
    """D11: `--out notes --format ply` exited 2 but wrote notes/ and moved the file to .notes.old."""
    (tmp_path / "notes").write_text("important")
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--frames", 3,
             "--out", tmp_path / "notes", "--format", "ply")
    assert_user_error(res, "is a file, not a folder")
    assert (tmp_path / "notes").read_text() == "important" and [p.name for p in tmp_path.iterdir()] == ["notes"]


def test_out_dot_is_refused(models, tmp_path):
    """D12: `--out .` crashed with a traceback."""
    (tmp_path / "mine.txt").write_text("x")
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--out", ".", cwd=tmp_path)
    assert_user_error(res, "current folder")
    assert [p.name for p in tmp_path.iterdir()] == ["mine.txt"]


def test_failed_run_leaves_no_parent_folders(models, tmp_path):
    """D19a: `--out new/a/b/o.glb` with a bad label left new/a/b."""
    res = fm("generate", "--models", models, "--sequence", "neutral,smirk", "--out", "new/a/b/o.glb", cwd=tmp_path)
    assert_user_error(res, "unknown label 'smirk'")
    assert list(tmp_path.iterdir()) == []


def test_every_output_target_is_checked_before_the_work(models, tmp_path):
    """D14: an unwritable --preview failed after the main output was written, leaving it."""
    (tmp_path / "file").write_text("in the way")
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--out", tmp_path / "o.npz",
             "--preview", tmp_path / "file" / "p.gif")
    assert_user_error(res, "cannot create output folder", "is a file")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_sigterm_is_clean_like_sigint(models, tmp_path):
    """D19b: SIGTERM left hidden temporaries (.o.npz.*.tmp.npz) in 8 of 8 runs."""
    import signal
    import time

    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "runtime"), str(REPO), env.get("PYTHONPATH", "")])
    labels = ",".join(["neutral", "high_smile", "mouth_open"] * 7)
    for out in ("o.npz", "frames"):
        proc = subprocess.Popen([sys.executable, "-m", "facemotion_runtime", "generate", "--models", str(models),
                                 "--sequence", labels, "--frames", "5000", "--threads", "1", "--out",
                                 str(tmp_path / out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
                                text=True)
        deadline = time.time() + 60
        while not any(p.name.startswith(f".{out}.") for p in tmp_path.iterdir()) and time.time() < deadline:
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.3)  # well inside the work: frames are being written
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        assert proc.returncode == 143, err
        assert err.strip().splitlines()[-1] == "facemotion: terminated", err
        assert list(tmp_path.iterdir()) == [], out


@pytest.mark.parametrize("fps", ["inf", "1e-300", "1e-40", "1e300", "nan"])
def test_bad_fps_is_a_user_error(models, tmp_path, fps):
    """D15: these frame rates wrote Infinity or non-increasing times into the glTF, with exit 0."""
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--fps", fps,
             "--out", tmp_path / "o.glb")
    assert_user_error(res, "fps must be a finite number from 0.01 to 1000")
    assert list(tmp_path.iterdir()) == []


def test_huge_sizes_are_refused_up_front(models, tmp_path):
    """D1: --frames 100000000 ended in a MemoryError traceback; D17: a GLB past 4 GiB in struct.error."""
    import time

    t0 = time.perf_counter()
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--frames", 100_000_000,
             "--out", tmp_path / "o.npz")
    assert_user_error(res, "frames per transition must be at most 10,000")
    res = fm("generate", "--models", models, "--sequence", ",".join(["neutral", "mouth_open"] * 550),
             "--frames", 31, "--out", tmp_path / "o.glb", "--format", "glb-frames")
    assert_user_error(res, "over the 4 GiB limit of the GLB format")
    assert time.perf_counter() - t0 < 60 and list(tmp_path.iterdir()) == []


def test_cli_startup_loads_neither_numpy_nor_onnxruntime():
    """cli.py's lazy import of the API did nothing while the package imported it eagerly."""
    code = ("import sys\nimport facemotion_runtime.cli as cli\ncli.parser().parse_args(['labels'])\n"
            "print(','.join(m for m in ('numpy', 'onnxruntime', 'trimesh', 'facemotion_runtime.api') "
            "if m in sys.modules))\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO / "runtime"), str(REPO)])
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""
    res = subprocess.run([sys.executable, "-c", "from facemotion_runtime import FaceMotion, Sequence; print(1)"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert res.stdout.strip() == "1", res.stderr


def test_variety_outside_0_1_is_a_user_error(models, tmp_path):
    res = fm("generate", "--models", models, "--sequence", "neutral,mouth_open", "--variety", "1.5",
             "--out", tmp_path / "o.npz")
    assert_user_error(res, "variety must be from 0")
    assert list(tmp_path.iterdir()) == []
