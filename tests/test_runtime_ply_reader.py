"""The numpy reader of our own binary PLY (``ply_fast``): the same arrays and checks as trimesh, else a fallback."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from facemotion_runtime.errors import MeshError
from facemotion_runtime.mesh_io import read_mesh, write_mesh
from facemotion_runtime.ply_fast import read_binary_ply


def _mesh(seed: int = 0, n: int = 40):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 3)) * 30.0, rng.integers(0, n, size=(2 * n, 3))


def test_fast_ply_matches_trimesh_on_written_mesh(tmp_path):
    v, f = _mesh()
    path = write_mesh(tmp_path / "m.ply", v, f)
    fast = read_binary_ply(path)
    ref = trimesh.load(path, process=False, maintain_order=True)
    assert fast is not None
    assert np.array_equal(fast[0], np.asarray(ref.vertices)) and fast[0].dtype == np.float64
    assert np.array_equal(fast[1], np.asarray(ref.faces)) and fast[1].dtype == np.int64
    m = read_mesh(path)
    assert np.array_equal(m.faces, f) and np.allclose(m.vertices, v, atol=1e-4)  # float32 on disk


def test_fast_ply_matches_trimesh_on_bundled_face(repo_root):
    face = repo_root / "models" / "face.ply"
    if not face.is_file():
        pytest.skip("models/face.ply not built")
    fast = read_binary_ply(face)
    ref = trimesh.load(face, process=False, maintain_order=True)
    assert fast is not None and np.array_equal(fast[0], ref.vertices) and np.array_equal(fast[1], ref.faces)


def test_other_plys_fall_back_to_trimesh(tmp_path):
    v, f = _mesh(1)
    ascii_path = tmp_path / "a.ply"
    ascii_path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.Trimesh(v, f, process=False), encoding="ascii"))
    quads = tmp_path / "q.ply"
    quads.write_text("ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
                     "property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
                     "0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n")
    assert read_binary_ply(ascii_path) is None and read_binary_ply(quads) is None
    assert np.array_equal(read_mesh(ascii_path).faces, f)
    assert len(read_mesh(quads).faces) == 2  # triangulated by trimesh
    good = write_mesh(tmp_path / "g.ply", v, f).read_bytes()
    (tmp_path / "t.ply").write_bytes(good[:-5])  # truncated: not ours to guess, trimesh reports it
    assert read_binary_ply(tmp_path / "t.ply") is None
    with pytest.raises(MeshError):
        read_mesh(tmp_path / "t.ply")


def test_fast_ply_keeps_the_shared_checks(tmp_path):
    v, f = _mesh(2)
    v[3, 1] = np.nan
    path = write_mesh(tmp_path / "nan.ply", np.nan_to_num(v), f)
    data = bytearray(path.read_bytes())
    body = data.index(b"end_header\n") + len(b"end_header\n")
    data[body + 12 * 3 + 4: body + 12 * 3 + 8] = np.float32(np.nan).tobytes()
    path.write_bytes(bytes(data))
    assert read_binary_ply(path) is not None
    with pytest.raises(MeshError, match="NaN"):
        read_mesh(path)
