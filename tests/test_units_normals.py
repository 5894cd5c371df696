"""One units table and one vertex_normals (area-weighted), shared by the runtime, the writers and training."""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime import gltf, units
from facemotion_runtime.errors import InputError
from facemotion_runtime.normals import vertex_normals


def test_unit_scale_is_millimetres_per_unit_and_names_the_valid_units():
    assert [units.unit_scale(u) for u in ("mm", "cm", "m")] == [1.0, 10.0, 1000.0]
    with pytest.raises(InputError, match="unknown units 'inch'; use one of mm, cm, m"):
        units.unit_scale("inch")


def test_every_unit_table_is_the_runtime_one():
    from training.data import readers, rig_files
    from training.data.synth import coma_layout

    assert readers.UNITS is rig_files.UNITS is coma_layout.UNITS is units.UNITS
    assert gltf.UNIT_TO_METRES == {"mm": 1e-3, "cm": 1e-2, "m": 1.0}


def test_normals_are_area_weighted():
    # vertex 0 is shared by a big triangle in the z=0 plane and a small one in the x=0 plane
    v = np.array([[0, 0, 0], [4, 0, 0], [0, 4, 0], [0, 0, 1], [0, 1, 0]], float)
    f = np.array([[0, 1, 2], [0, 3, 4]])
    n = vertex_normals(v, f)
    expected = np.array([0.0, 0.0, 16.0]) + np.array([-1.0, 0.0, 0.0])  # cross products: 2 x area each
    np.testing.assert_allclose(n[0], expected / np.linalg.norm(expected), atol=1e-12)
    np.testing.assert_allclose(n[1], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(n[3], [-1, 0, 0], atol=1e-12)


def test_normals_batched_undefined_and_the_gltf_variant():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(3, 6, 3))
    f = np.array([[0, 1, 2], [0, 2, 3], [1, 2, 4]])  # vertex 5 is in no face
    batch = vertex_normals(v, f)
    assert batch.shape == (3, 6, 3) and batch.dtype == np.float64
    for t in range(3):
        np.testing.assert_array_equal(batch[t], vertex_normals(v[t], f))
    np.testing.assert_allclose(np.linalg.norm(batch[:, :5], axis=-1), 1.0, atol=1e-12)
    assert np.all(batch[:, 5] == 0)
    g = gltf.vertex_normals(v, f)
    assert g.dtype == np.float32 and np.all(g[:, 5] == [0, 0, 1])
    np.testing.assert_array_equal(g[:, :5], batch[:, :5].astype(np.float32))
