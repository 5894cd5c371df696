"""Mesh I/O, topology checks and sequences: round trips and every user error."""

from __future__ import annotations

import os

import numpy as np
import pytest
import trimesh
from facemotion_runtime import (
    InputError,
    MeshError,
    OutputError,
    Sequence,
    TopologyError,
    read_mesh,
    write_mesh,
)
from facemotion_runtime.mesh_io import check_topology


@pytest.fixture()
def grid():
    m = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(0)
    order = rng.permutation(len(m.vertices))  # a vertex order trimesh would not produce itself
    inv = np.argsort(order)
    return m.vertices[order] * 50.0, inv[m.faces]


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_roundtrip_keeps_vertex_order(tmp_path, grid, suffix):
    v, f = grid
    path = write_mesh(tmp_path / f"m{suffix}", v, f)
    mesh = read_mesh(path)
    np.testing.assert_allclose(mesh.vertices, v, atol=1e-5)
    np.testing.assert_array_equal(mesh.faces, f)
    assert not list(tmp_path.glob(".*tmp*"))


def test_quads_are_triangulated_and_duplicates_kept(tmp_path):
    text = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 0\nf 1 2 3 4\nf 1 2 5\n"
    (tmp_path / "q.obj").write_text(text)
    mesh = read_mesh(tmp_path / "q.obj")
    assert mesh.vertices.shape == (5, 3)  # the duplicate vertex 5 is not merged
    assert mesh.faces.shape == (3, 3)


def test_ict_neutral_reads_in_order(ict_dir):
    mesh = read_mesh(ict_dir / "neutral.obj")
    assert mesh.vertices.shape == (11248, 3)
    first = [float(x) for x in (ict_dir / "neutral.obj").read_text().split("\nv ", 2)[1].split()[:3]]
    np.testing.assert_allclose(mesh.vertices[0], first)
    assert mesh.faces.max() == 11247


@pytest.mark.parametrize("content, needle", [
    (b"this is not a mesh\n", "could not be read"),
    (b"", "could not be read"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    (b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or inf"),
    (b"v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or inf"),
])
def test_bad_obj_files_give_one_clear_error(tmp_path, content, needle):
    p = tmp_path / "bad.obj"
    p.write_bytes(content)
    with pytest.raises(MeshError, match=needle):
        read_mesh(p)


def test_truncated_ply(tmp_path, grid):
    v, f = grid
    good = write_mesh(tmp_path / "g.ply", v, f).read_bytes()
    bad = tmp_path / "t.ply"
    bad.write_bytes(good[: len(good) // 2])
    with pytest.raises(MeshError):
        read_mesh(bad)


def test_missing_and_wrong_suffix(tmp_path):
    with pytest.raises(MeshError, match="does not exist"):
        read_mesh(tmp_path / "nope.obj")
    (tmp_path / "m.stl").write_text("solid x\nendsolid x\n")
    with pytest.raises(MeshError, match="not an .obj or .ply"):
        read_mesh(tmp_path / "m.stl")


def test_topology_check(grid, tmp_path):
    v, f = grid
    mesh = read_mesh(write_mesh(tmp_path / "m.ply", v, f))
    check_topology(mesh, len(v), mesh.topology_hash)
    with pytest.raises(TopologyError, match="vertices but the model expects"):
        check_topology(mesh, len(v) + 1)
    with pytest.raises(TopologyError, match="different faces"):
        check_topology(mesh, len(v), "0" * 16)


def _sequence(grid, T=4):
    v, f = grid
    verts = np.stack([v * (1 + 0.01 * t) for t in range(T)])
    return Sequence(verts, f, np.arange(10), [f"l{t}" for t in range(T)], fps=25.0)


def test_sequence_npz_and_frames(tmp_path, grid):
    seq = _sequence(grid)
    back = Sequence.load(seq.save(tmp_path / "s.npz"))
    np.testing.assert_array_equal(back.vertices, seq.vertices)
    assert back.labels == seq.labels and back.fps == 25.0 and back.units == "mm"
    assert back.landmarks.shape == (4, 10, 3)
    for fmt in ("obj", "ply"):
        out = seq.save(tmp_path / f"frames_{fmt}", format=fmt)
        files = sorted(out.glob("frame_*"))
        assert [p.name for p in files] == [f"frame_{t:05d}.{fmt}" for t in range(4)]
        assert sorted(p.name for p in out.iterdir() if p not in files) == [".facemotion-frames.json"]
        np.testing.assert_allclose(read_mesh(files[2]).vertices, seq.vertices[2], atol=1e-4)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_sequence_rejects_bad_input(grid):
    v, f = grid
    with pytest.raises(MeshError, match="NaN"):
        Sequence(np.full((2, len(v), 3), np.nan), f, np.arange(3))
    with pytest.raises(InputError, match="labels"):
        Sequence(np.stack([v, v]), f, np.arange(3), ["a"])


def test_unwritable_output(tmp_path, grid):
    blocker = tmp_path / "file"
    blocker.write_text("x")  # a file where a folder is needed: unwritable for everyone, root included
    with pytest.raises(OutputError, match="choose a writable path"):
        _sequence(grid).save(blocker / "s.npz")
    with pytest.raises(OutputError):
        _sequence(grid).save(blocker / "frames", format="obj")
    assert blocker.read_text() == "x"


def test_failed_frame_write_leaves_nothing(tmp_path, grid, monkeypatch):
    import facemotion_runtime.writers.frames as sequence_module

    calls = {"n": 0}
    real = sequence_module.write_mesh

    def flaky(path, v, f):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError(28, "No space left on device")
        return real(path, v, f)

    monkeypatch.setattr(sequence_module, "write_mesh", flaky)
    with pytest.raises(OutputError, match="No space left on device; free some disk space"):
        _sequence(grid).save(tmp_path / "frames", format="obj")
    assert list(tmp_path.iterdir()) == []


def test_outputs_get_normal_permissions(tmp_path, grid):
    seq = _sequence(grid)
    mask = os.umask(0o022)
    os.umask(mask)
    assert (seq.save(tmp_path / "s.npz").stat().st_mode & 0o777) == 0o666 & ~mask
    assert (seq.save(tmp_path / "frames").stat().st_mode & 0o777) == 0o777 & ~mask
