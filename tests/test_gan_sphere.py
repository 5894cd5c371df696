"""The torch sphere twin (training/gan/sphere_torch.py) matches the numpy maths and has finite gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from facemotion_runtime import sphere

from training.gan import sphere_torch as st


def _points(seed: int, m: int = 6) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return sphere.normalise_point(rng.normal(size=(m, 29, 68, 3)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_parity_with_numpy(seed):
    q = _points(seed)
    p = q[0]
    t = lambda x: torch.from_numpy(np.ascontiguousarray(x))  # noqa: E731
    np.testing.assert_allclose(st.inner(t(p), t(q)).numpy(), sphere.inner(p, q), atol=1e-12)
    np.testing.assert_allclose(st.distance(t(p), t(q)).numpy(), sphere.distance(p, q), atol=1e-10)
    v = sphere.log_map(p, q)
    np.testing.assert_allclose(st.log_map(t(p), t(q)).numpy(), v, atol=1e-10)
    np.testing.assert_allclose(st.exp_map(t(p), t(v * 0.7)).numpy(), sphere.exp_map(p, v * 0.7), atol=1e-10)
    np.testing.assert_allclose(st.to_tangent(t(p), t(q)).numpy(), sphere.to_tangent(p, q), atol=1e-12)
    tau = np.array([0.0, 0.3, 1.0])
    np.testing.assert_allclose(st.geodesic(t(p), t(q[1]), t(tau)).numpy(), sphere.geodesic(p, q[1], tau), atol=1e-10)
    # flattened (n, 204) layout with dims=2 is the same maths
    np.testing.assert_allclose(st.log_map(t(p.reshape(29, 204)), t(q.reshape(-1, 29, 204)), dims=2).numpy(),
                               v.reshape(-1, 29, 204), atol=1e-10)


def test_limits_match_numpy():
    p = _points(3, 1)[0]
    tp = torch.from_numpy(p)
    np.testing.assert_allclose(st.exp_map(tp, torch.zeros_like(tp)).numpy(), p, atol=1e-15)
    assert float(st.norm(st.log_map(tp, tp))) < 1e-12
    anti = st.log_map(tp, -tp).numpy()
    np.testing.assert_allclose(anti, sphere.log_map(p, -p), atol=1e-10)
    assert abs(sphere.norm(anti) - np.pi) < 1e-10
    np.testing.assert_allclose(st.sinc(torch.tensor([0.0, 1e-5, 0.5])).numpy(),
                               np.sinc(np.array([0.0, 1e-5, 0.5]) / np.pi), atol=1e-12)


def test_gradients_finite_at_zero_and_identity():
    p = torch.from_numpy(_points(4, 1)[0])
    v = torch.zeros_like(p, requires_grad=True)
    st.exp_map(p, v).sum().backward()
    assert torch.isfinite(v.grad).all()
    q = p.clone().requires_grad_(True)
    st.log_map(p, q).pow(2).sum().backward()
    assert torch.isfinite(q.grad).all()
    # exp then log is the identity for |v| < pi, and so is its Jacobian and stays finite
    w = st.normalise_point(st.to_tangent(p, torch.randn_like(p))) * 1.3
    w = w.clone().requires_grad_(True)
    back = st.log_map(p, st.exp_map(p, w))
    np.testing.assert_allclose(back.detach().numpy(), w.detach().numpy(), atol=1e-10)
    back.sum().backward()
    assert torch.isfinite(w.grad).all()
