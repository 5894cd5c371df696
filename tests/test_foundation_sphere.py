"""Properties of the unit Hilbert sphere maps (runtime/facemotion_runtime/sphere.py)."""

from __future__ import annotations

import numpy as np
from facemotion_runtime import sphere
from hypothesis import given, settings
from hypothesis import strategies as st

N, K = 29, 68


def _point(seed: int, n: int = N) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, K, 3))
    return sphere.normalise_point(q)


seeds = st.integers(0, 2**31 - 1)


@settings(max_examples=40, deadline=None)
@given(seeds, seeds)
def test_exp_log_inverse(a, b):
    p, q = _point(a), _point(b)
    np.testing.assert_allclose(sphere.exp_map(p, sphere.log_map(p, q)), q, atol=1e-10)


@settings(max_examples=40, deadline=None)
@given(seeds, seeds, st.floats(0.0, 3.0))
def test_exp_stays_on_sphere(a, b, length):
    p = _point(a)
    v = sphere.to_tangent(p, _point(b + 1 if b == a else b))
    v = v / sphere.norm(v) * length
    assert abs(sphere.norm(sphere.exp_map(p, v)) - 1.0) < 1e-12
    assert abs(sphere.inner(p, v)) < 1e-12


@settings(max_examples=20, deadline=None)
@given(seeds)
def test_log_of_self_is_zero(a):
    p = _point(a)
    assert sphere.norm(sphere.log_map(p, p)) < 1e-12
    np.testing.assert_allclose(sphere.exp_map(p, np.zeros_like(p)), p)


@settings(max_examples=30, deadline=None)
@given(seeds, seeds, st.floats(0.0, 1.0))
def test_geodesic_distance_scales_with_tau(a, b, tau):
    p, q = _point(a), _point(b)
    psi = sphere.geodesic(p, q, tau)
    assert abs(sphere.distance(p, psi) - tau * sphere.distance(p, q)) < 1e-9
    assert abs(sphere.distance(psi, q) - (1 - tau) * sphere.distance(p, q)) < 1e-9


def test_geodesic_vector_of_taus_and_batches():
    p, q = _point(1), _point(2)
    taus = np.linspace(0, 1, 30)
    g = sphere.geodesic(p, q, taus)
    assert g.shape == (30, N, K, 3)
    np.testing.assert_allclose(g[0], p, atol=1e-12)
    np.testing.assert_allclose(g[-1], q, atol=1e-10)
    batch_p = np.stack([_point(i) for i in range(5)])
    batch_q = np.stack([_point(10 + i) for i in range(5)])
    d = sphere.distance(batch_p, batch_q)
    assert d.shape == (5,)
    np.testing.assert_allclose(d, [sphere.distance(a, b) for a, b in zip(batch_p, batch_q)])


def test_karcher_mean_of_copies_is_the_point():
    q = _point(3)
    mu = sphere.karcher_mean(np.stack([q] * 6))
    np.testing.assert_allclose(mu, q, atol=1e-12)


def test_karcher_mean_is_stationary_and_symmetric():
    p = _point(4)
    v = sphere.to_tangent(p, _point(5))
    v *= 0.4 / sphere.norm(v)
    pair = np.stack([sphere.exp_map(p, v), sphere.exp_map(p, -v)])
    np.testing.assert_allclose(sphere.karcher_mean(pair), p, atol=1e-9)
    qs = np.stack([sphere.exp_map(p, 0.3 * sphere.to_tangent(p, _point(20 + i))) for i in range(8)])
    mu = sphere.karcher_mean(qs)
    assert sphere.norm(sphere.log_map(mu, qs).mean(axis=0)) < 1e-9


def test_antipodal_and_degenerate_give_no_nan():
    p = _point(6)
    v = sphere.log_map(p, -p)
    assert np.all(np.isfinite(v))
    assert abs(sphere.norm(v) - np.pi) < 1e-12
    assert abs(sphere.inner(p, v)) < 1e-12
    np.testing.assert_allclose(sphere.exp_map(p, v), -p, atol=1e-12)
    assert abs(sphere.distance(p, -p) - np.pi) < 1e-12
    # nearly equal points: no cancellation blow-up
    q = sphere.normalise_point(p + 1e-9 * _point(7))
    assert np.all(np.isfinite(sphere.log_map(p, q)))
    assert sphere.distance(p, q) < 1e-8


def test_log_stays_tangent_near_the_antipode():
    """Within 1e-12 of -p, log_p(q) is tangent at p and has length d(p, q) (issue 11; 0.39 before the fix)."""
    worst, rng = 0.0, np.random.default_rng(5)
    for seed in range(60):
        p = _point(seed)
        for eps in (1e-15, 1e-14, 1e-13, 1e-12):
            d = sphere.to_tangent(p, rng.normal(size=p.shape))
            q = sphere.normalise_point(-p + eps * d / sphere.norm(d))
            v = sphere.log_map(p, q)
            worst = max(worst, float(abs(sphere.inner(p, v)) / sphere.norm(v)))
            assert abs(sphere.norm(v) - sphere.distance(p, q)) < 1e-9
    assert worst < 1e-9, worst
