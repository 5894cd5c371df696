"""Bad meshes, tracks and arguments get one FaceMotionError with a one-line message (issue 11, D2-D4, D16, D19c).

The CLI runs in-process (``cli.main``) so that each case costs milliseconds; ``test_cli.py`` runs the
real subprocess.
"""

from __future__ import annotations

import io
import re
import shutil
import warnings
import zipfile

import numpy as np
import pytest
from facemotion_runtime import cli
from facemotion_runtime.errors import FaceMotionError, InputError, MeshError
from facemotion_runtime.mesh_io import read_mesh, write_mesh
from facemotion_runtime.tracks import read_track

PROGRESS = re.compile(r"\d+/\d+ \[")  # a tqdm progress line (the output layer's), not a message


def run_cli(capsys, *args) -> tuple[int, str]:
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    _, err = capsys.readouterr()
    return code, err


def assert_one_line_error(code, err, *needles):
    lines = [ln for ln in re.split(r"[\r\n]", err) if ln.strip() and not PROGRESS.search(ln)]
    assert code == 2 and len(lines) == 1 and lines[0].startswith("facemotion: error: "), err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]


def _triangle_ply(tmp_path):
    v = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    return write_mesh(tmp_path / "t.ply", v, np.array([[0, 1, 2]]))


# ------------------------------------------------------------------------------------------ meshes
def test_ply_with_a_duplicated_property_is_a_mesh_error(tmp_path):
    data = _triangle_ply(tmp_path).read_bytes()
    head, body = data.split(b"end_header\n", 1)
    dup = tmp_path / "dup.ply"
    dup.write_bytes(head.replace(b"property float x\n", b"property float x\nproperty float x\n", 1)
                    + b"end_header\n" + body)
    assert b"property float x\nproperty float x" in dup.read_bytes() or b"property double x" in head
    if b"property double x" in head:
        dup.write_bytes(head.replace(b"property double x\n", b"property double x\nproperty double x\n", 1)
                        + b"end_header\n" + body)
    with pytest.raises(MeshError, match="property 'x' twice"):
        read_mesh(dup)


def test_ply_header_claiming_more_than_the_file_holds(tmp_path):
    data = _triangle_ply(tmp_path).read_bytes()
    huge = tmp_path / "huge.ply"
    huge.write_bytes(data.replace(b"element vertex 3\n", b"element vertex 1000000000000\n", 1))
    with pytest.raises(MeshError, match="truncated or its header is wrong"):
        read_mesh(huge)


def test_obj_with_a_non_utf8_byte_is_read(tmp_path):
    p = tmp_path / "latin.obj"
    p.write_bytes(b"# caf\xe9 \xff\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    m = read_mesh(p)
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(m.faces, [[0, 1, 2]])


def test_obj_mtllib_is_never_followed(tmp_path):
    (tmp_path / "secret.mtl").write_text("newmtl x\nKd 1 0 0\n")
    p = tmp_path / "m.obj"
    p.write_text("mtllib secret.mtl\nusemtl x\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    opened = []

    def hook(event, args):
        if event == "open" and isinstance(args[0], str) and args[0].endswith(".mtl"):
            opened.append(args[0])
    import sys
    sys.addaudithook(hook)
    read_mesh(p)
    assert opened == []


def test_mesh_path_that_is_a_folder_or_a_device(fm, tmp_path, capsys, models):
    with pytest.raises(MeshError, match="is a folder"):
        read_mesh(tmp_path)
    with pytest.raises(MeshError, match="not a regular file"):
        read_mesh("/dev/null")
    for mesh, needle in ((tmp_path, "is a folder"), ("/dev/null", "not a regular file")):
        code, err = run_cli(capsys, "generate", "--models", models, "--sequence", "neutral,eyebrow",
                            "--mesh", mesh, "--out", tmp_path / "o.npz")
        assert_one_line_error(code, err, needle)


def test_huge_coordinates_are_refused_not_frozen(fm, tmp_path, capsys, models):
    mesh = tmp_path / "big.obj"
    mesh.write_text("".join(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in fm.face.vertices * 1e300) +
                    "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in fm.face.faces))
    with pytest.raises(MeshError, match="check the units"):
        read_mesh(mesh)
    track = np.asarray(fm.face.vertices[fm.landmark_indices])[None].repeat(5, 0) * 1e300
    np.savez(tmp_path / "big.npz", landmarks=track)
    code, err = run_cli(capsys, "transfer", "--models", models, "--source", tmp_path / "big.npz",
                        "--out", tmp_path / "o.npz")
    assert_one_line_error(code, err, "check the units")
    assert not (tmp_path / "o.npz").exists()


# ------------------------------------------------------------------------------------------ tracks
def _landmarks(fm, frames=5):
    lm = fm.face.vertices[fm.landmark_indices]
    return lm[None] + np.random.default_rng(0).normal(0, 0.5, (frames, len(lm), 3))


def _npz_with_header(path, key, shape, payload=b""):
    """An .npz whose member ``key`` declares ``shape`` (float64) but holds only ``payload``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": shape})
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr(f"{key}.npy", buf.getvalue() + payload)


def _sources(fm, tmp_path):
    lm = _landmarks(fm)
    k = lm.shape[1]
    np.savez(tmp_path / "neutral_shape.npz", landmarks=lm, neutral=lm[:2])
    np.savez(tmp_path / "neutral_strings.npz", landmarks=lm, neutral=np.full((k, 3), "x"))
    np.save(tmp_path / "renamed.npy", lm)
    shutil.move(tmp_path / "renamed.npy", tmp_path / "renamed.npz")
    np.savez(tmp_path / "good.npz", landmarks=lm)
    data = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "truncated.npz").write_bytes(data[: len(data) // 2])
    with zipfile.ZipFile(tmp_path / "bomb.npz", "w", zipfile.ZIP_DEFLATED) as zf:  # 96 MB of zeros, 90 kB
        with zf.open("landmarks.npy", "w", force_zip64=True) as fh:
            np.lib.format.write_array(fh, np.zeros((4000, 1000, 3)))
    _npz_with_header(tmp_path / "claims.npz", "landmarks", (10**12, k, 3), b"\0" * 4096)
    n = len(fm.face.vertices)
    np.savez(tmp_path / "negative.npz", vertices=np.zeros((3, n, 3)) + fm.face.vertices,
             landmark_indices=np.r_[-1, fm.landmark_indices[1:]])
    return {"neutral_shape": "'neutral' must be", "neutral_strings": "'neutral' must be numbers",
            "renamed": "single .npy", "truncated": "truncated", "bomb": "claims shape",
            "claims": "claims shape", "negative": "landmark_indices"}


def test_bad_transfer_sources(fm, tmp_path, capsys, models, monkeypatch):
    try:
        from facemotion_runtime import safe_npz
        monkeypatch.setattr(safe_npz, "MAX_ARRAY_BYTES", 64 << 20)  # the bomb expands to 96 MB
    except ImportError:  # the code before the fix (this test must fail there, not error)
        pass
    cases = _sources(fm, tmp_path)
    for name, needle in cases.items():
        with pytest.raises(InputError, match=re.escape(needle)):
            read_track(tmp_path / f"{name}.npz", fm.landmark_indices)
        code, err = run_cli(capsys, "transfer", "--models", models, "--source", tmp_path / f"{name}.npz",
                            "--out", tmp_path / "o.npz")
        assert_one_line_error(code, err, needle)
    assert not (tmp_path / "o.npz").exists()
    track, neutral = read_track(tmp_path / "good.npz", fm.landmark_indices)
    assert track.shape == (5, 68, 3) and neutral is None


def test_source_that_is_a_device(fm):
    with pytest.raises(InputError, match="not a regular file"):
        read_track("/dev/null", fm.landmark_indices)


def test_transfer_neutral_shape_and_scale_through_the_api(fm):
    lm = _landmarks(fm)
    with pytest.raises(InputError, match="source neutral must have shape"):
        fm.transfer(lm, source_neutral=np.stack([lm[0], lm[0]]))
    with pytest.raises(InputError, match="must hold numbers"):
        fm.transfer(lm, source_neutral=np.full((68, 3), "x"))
    with pytest.raises(InputError, match="all coincide"):
        fm.transfer(np.zeros((3, 68, 3)))


# --------------------------------------------------------------------------------------- arguments
def test_negative_seed(fm, tmp_path, capsys, models):
    with pytest.raises(InputError, match="seed must be a non-negative integer"):
        fm.generate(["neutral", "eyebrow"], seed=-1, frames=3)
    code, err = run_cli(capsys, "generate", "--models", models, "--sequence", "neutral,eyebrow", "--seed", -1,
                        "--out", tmp_path / "o.npz")
    assert_one_line_error(code, err, "seed")


@pytest.mark.parametrize("threads", ["99999999999999999999", "-3", "5000"])
def test_threads_out_of_range(tmp_path, capsys, models, threads):
    code, err = run_cli(capsys, "generate", "--models", models, "--sequence", "neutral,eyebrow",
                        "--threads", threads, "--out", tmp_path / "o.npz")
    assert_one_line_error(code, err, "threads must be an integer from 1 to")


@pytest.mark.parametrize("argv, needle", [
    (["generate", "--sequence", "neutral,eyebrow"], "--out"),
    (["generate", "--out", "x.npz", "--sequence", "neutral,eyebrow", "--frames", "many"], "invalid int"),
    (["dance"], "invalid choice"),
])
def test_argparse_errors_are_one_line(capsys, argv, needle):
    code, err = run_cli(capsys, *argv)
    assert_one_line_error(code, err, needle, "--help")


def test_warnings_never_reach_stderr(capsys, monkeypatch):
    def noisy(args):
        np.float64(1e308) * 10  # numpy RuntimeWarning: overflow
        warnings.warn("trimesh says something", UserWarning, stacklevel=1)
        raise FaceMotionError("the problem\nand its fix on a second line")
    monkeypatch.setattr(cli, "run", noisy)
    code, err = run_cli(capsys, "labels")
    assert_one_line_error(code, err, "the problem and its fix")


def test_real_process_stderr_is_one_line(models, tmp_path):
    """The same checks in a real ``facemotion`` process (no pytest warning filters or capture)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(repo / "runtime"), str(repo)]))
    for extra, needle in ((["--threads", "99999999999999999999", "--mesh", "/dev/null"], "threads"),):
        res = subprocess.run([sys.executable, "-m", "facemotion_runtime", "generate", "--models", str(models),
                              "--sequence", "neutral,eyebrow", "--out", str(tmp_path / "o.npz"), *extra],
                             capture_output=True, text=True, env=env, timeout=120)
        assert_one_line_error(res.returncode, res.stderr, needle)
