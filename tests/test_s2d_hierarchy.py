"""Mesh hierarchy (decimation, down/up-sampling) and spiral neighbourhoods of S2D-Dec."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from facemotion_runtime.mesh_io import read_mesh

from training.s2d.hierarchy import build_hierarchy
from training.s2d.spirals import extract_spirals, ordered_rings
from training.toy import half_sphere

ICT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "ict-face"


def grid_mesh(n: int = 71, spacing: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n grid (n=71: 5,041 vertices, CoMA-sized), mm, in the z=0 plane."""
    x, y = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    a, b, c, d = i.ravel(), i.ravel() + n, i.ravel() + n + 1, i.ravel() + 1
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def bowl() -> tuple[np.ndarray, np.ndarray]:
    """The CoMA-sized grid bent into a shallow bowl (a flat grid has no quadric error to rank collapses)."""
    v, f = grid_mesh()
    v[:, 2] = 0.002 * ((v[:, 0] - 70.0) ** 2 + (v[:, 1] - 70.0) ** 2)
    return v, f


MESHES = {"bowl": bowl, "half_sphere": lambda: half_sphere(subdivisions=5)}  # ~5k vertices, open boundary


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path / "cache"))


def check_hierarchy(h, vertices: np.ndarray) -> None:
    n = len(vertices)
    assert h.levels == 4 and len(h.vertices) == 5
    for lvl in range(1, 5):
        ratio = n / 4 ** lvl / h.sizes[lvl]
        assert 0.6 < ratio < 1.6, (lvl, h.sizes)
    np.testing.assert_allclose(h.vertices[0], vertices, atol=1e-4)
    for lvl in range(4):
        fine, coarse = h.vertices[lvl], h.vertices[lvl + 1]
        d = h.down_idx[lvl]
        assert d.dtype == np.int64 and len(np.unique(d)) == len(d) and d.max() < len(fine)
        np.testing.assert_array_equal(coarse, fine[d])  # down-sampling is a selection
        ui, uw = h.up_idx[lvl], h.up_w[lvl]
        assert ui.shape == (len(fine), 3) and ui.dtype == np.int64 and uw.dtype == np.float32
        assert ui.min() >= 0 and ui.max() < len(coarse)
        assert np.all(uw >= 0) and np.all((uw > 0).sum(1) <= 3)
        np.testing.assert_allclose(uw.sum(1), 1.0, atol=1e-5)
        # kept vertices copy their coarse vertex exactly
        np.testing.assert_array_equal(ui[d, 0], np.arange(len(coarse)))
        np.testing.assert_array_equal(uw[d, 0], 1.0)
        # up-sampled positions lie close to the fine vertices (a linear field, the coordinates)
        up = (coarse[ui] * uw[..., None]).sum(1)
        err = np.linalg.norm(up - fine, axis=1)
        edge = np.linalg.norm(coarse[h.faces[lvl + 1][:, 0]] - coarse[h.faces[lvl + 1][:, 1]], axis=1).mean()
        assert np.median(err) < 0.2 * edge, (lvl, np.median(err), edge)
        assert h.spirals[lvl].shape == (len(fine), 9)


def check_spirals(spirals: np.ndarray, faces: np.ndarray, n: int) -> None:
    assert np.array_equal(spirals[:, 0], np.arange(n))
    assert spirals.min() >= 0 and spirals.max() < n
    mesh = trimesh.Trimesh(np.zeros((n, 3)), faces, process=False)
    oriented = {(a, b) for f in faces.tolist() for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    checked = 0
    for v, nbrs in enumerate(mesh.vertex_neighbors):
        if len(nbrs) <= spirals.shape[1] - 1:
            assert set(nbrs) <= set(spirals[v].tolist()), v  # contains its 1-ring
        ring = spirals[v, 1:1 + len(nbrs)].tolist()
        if set(ring) == set(nbrs) and len(nbrs) >= 3:
            # consecutive 1-ring vertices follow the face winding: (v, a, b) is a face, i.e. a->b oriented
            steps = [(a, b) for a, b in zip(ring[:-1], ring[1:])]
            assert all(s in oriented for s in steps), v
            checked += 1
    assert checked > 0.5 * n


@pytest.mark.parametrize("name", sorted(MESHES))
def test_hierarchy_levels_and_maps(name):
    v, f = MESHES[name]()
    h = build_hierarchy(v, f)
    check_hierarchy(h, v)
    for lvl in range(5):
        check_spirals(h.spirals[lvl], h.faces[lvl], h.sizes[lvl])


def test_linear_field_exact_on_flat_mesh():
    v, f = grid_mesh()
    h = build_hierarchy(v, f, levels=3)
    a = np.array([0.3, -1.7, 0.0])
    for lvl in range(3):
        field = h.vertices[lvl + 1] @ a
        up = (field[h.up_idx[lvl]] * h.up_w[lvl]).sum(1)
        exact = np.abs(up - h.vertices[lvl] @ a) < 1e-3
        # exact everywhere but near the border, where fine vertices fall outside the shrunken coarse mesh
        xy = h.vertices[lvl][:, :2]
        inner = np.all((xy > 10.0) & (xy < 130.0), axis=1)
        assert exact[inner].all(), (lvl, exact[inner].mean())
        assert exact.mean() > 0.95


def test_cached_and_deterministic(tmp_path):
    v, f = half_sphere(subdivisions=5)
    h1 = build_hierarchy(v, f)
    files = list((tmp_path / "cache" / "hierarchy").glob("*.npz"))
    assert len(files) == 1
    h2 = build_hierarchy(v, f)  # from the cache
    h3 = build_hierarchy(v, f, cache=False)  # rebuilt
    for h in (h2, h3):
        for a, b in zip(h1.to_arrays().values(), h.to_arrays().values()):
            np.testing.assert_array_equal(a, b)
    h4 = build_hierarchy(v, f, spiral_length=12)
    assert h4.spirals[0].shape[1] == 12 and len(list(files[0].parent.glob("*.npz"))) == 2


def test_spiral_ring_order_and_dilation():
    v, f = grid_mesh(9)
    s = extract_spirals(f, len(v), length=13)
    rings = ordered_rings(f, len(v))
    centre = 4 * 9 + 4
    assert s[centre, 1:7].tolist() == rings[centre]  # 1-ring first, in winding order
    assert len(set(s[centre].tolist())) == 13  # then new 2-ring vertices, no repeats
    sd = extract_spirals(f, len(v), length=6, dilation=2)
    np.testing.assert_array_equal(sd[centre], extract_spirals(f, len(v), length=12)[centre, ::2])


def test_short_spirals_repeat_their_own_vertices():
    tet = np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])
    s = extract_spirals(tet, 4, length=9)
    assert s.shape == (4, 9)
    for v in range(4):
        assert s[v, 0] == v and set(s[v].tolist()) == {0, 1, 2, 3}
        np.testing.assert_array_equal(s[v, 4:8], s[v, :4])  # cyclic repetition


def test_ict_face_hierarchy():
    if not (ICT / "neutral.obj").is_file():
        pytest.skip(f"ICT-FaceKit data not found at {ICT} (shared data absent)")
    m = read_mesh(ICT / "neutral.obj")
    v = m.vertices * 10.0  # cm -> mm
    h = build_hierarchy(v, m.faces)
    assert h.sizes[0] == 11248
    check_hierarchy(h, v)
    check_spirals(h.spirals[0], h.faces[0], h.sizes[0])
