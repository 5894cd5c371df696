"""Motion3DGAN networks: shapes, the tangent/unit contract, losses, and ONNX export parity."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from facemotion_runtime import sphere

from training.gan import sphere_torch as st
from training.gan.losses import critic_loss, generator_loss, gradient_penalty
from training.gan.models import Critic, ExportGenerator, Generator, ModelConfig


def _nets(num_labels: int = 13, **kw):
    torch.manual_seed(0)
    cfg = ModelConfig(num_labels=num_labels, **kw)
    p = st.normalise_point(torch.randn(29, 68, 3, dtype=torch.float64)).float()
    return cfg, Generator(cfg, p), Critic(cfg)


def test_generator_outputs_tangent_and_export_contract():
    cfg, G, _ = _nets()
    z = torch.randn(5, 128)
    s, e = torch.tensor([0, 1, 2, 3, 12]), torch.tensor([4, 0, 7, 3, 1])
    with torch.no_grad():
        v, a = G(z, s, e)
        q, amp = ExportGenerator(G, -1.0, 0.5)(z, s, e)
        v2, _ = G(z, s, torch.tensor([5, 0, 7, 3, 1]))
    assert v.shape == (5, 29, 204) and a.shape == (5,)
    assert float(st.inner(G.p, v, dims=2).abs().max()) < 1e-6  # on the tangent space at p
    assert q.shape == (5, 29, 68, 3) and q.dtype == torch.float32
    np.testing.assert_allclose(sphere.norm(q.double().numpy()), 1.0, atol=1e-5)
    assert (amp > 0).all()
    # different labels or noise change the output
    assert float((v2[0] - v[0]).abs().max()) > 1e-4 and float((v2[1] - v[1]).abs().max()) == 0.0


def test_critic_and_losses_are_finite_and_penalty_counts():
    cfg, G, D = _nets(4)
    z = torch.randn(8, 128)
    s, e = torch.randint(0, 4, (8,)), torch.randint(0, 4, (8,))
    fv, fa = G(z, s, e)
    rv = st.to_tangent(G.p, torch.randn(8, 29, 204) * 0.05, dims=2)
    ra = torch.randn(8)
    assert D(rv, ra, s, e).shape == (8,)
    loss, logs = critic_loss(D, rv, ra, fv.detach(), fa.detach(), s, e)
    loss.backward()
    assert all(torch.isfinite(p.grad).all() for p in D.parameters() if p.grad is not None)
    gp = gradient_penalty(D, rv, ra, fv.detach(), fa.detach(), s, e)
    assert float(gp) >= 0 and np.isfinite(logs["wdist"])
    lg, logs_g = generator_loss(D, fv, fa, rv, ra, s, e)
    lg.backward()
    assert logs_g["rec"] > 0 and all(p.grad is not None for p in G.parameters())


def test_sized_for_cpu():
    cfg, G, D = _nets()
    n_g = sum(p.numel() for p in G.parameters())
    assert n_g * 4 < 5e6, f"generator has {n_g} parameters, over the ~5 MB ONNX budget"


@pytest.mark.filterwarnings("ignore")
@pytest.mark.parametrize("amp_from_motion", [False, True])
def test_onnx_export_matches_onnxruntime(tmp_path, amp_from_motion):
    ort = pytest.importorskip("onnxruntime")
    _, G, _ = _nets(amp_from_motion=amp_from_motion)
    model = ExportGenerator(G, -1.2, 0.4).eval()
    z = torch.randn(3, 128)
    s, e = torch.tensor([0, 5, 12]), torch.tensor([3, 0, 12])
    path = tmp_path / "g.onnx"
    torch.onnx.export(model, (z, s, e), str(path), dynamo=False, opset_version=17,
                      input_names=["z", "start", "end"], output_names=["srvf", "amplitude"],
                      dynamic_axes={"z": {0: "B"}, "start": {0: "B"}, "end": {0: "B"}, "srvf": {0: "B"},
                                    "amplitude": {0: "B"}})
    assert path.stat().st_size < 5e6
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    z2 = torch.randn(7, 128)
    s2, e2 = torch.randint(0, 13, (7,)), torch.randint(0, 13, (7,))
    q_ort, a_ort = sess.run(None, {"z": z2.numpy(), "start": s2.numpy(), "end": e2.numpy()})
    with torch.no_grad():
        q_t, a_t = model(z2, s2, e2)
    np.testing.assert_allclose(q_ort, q_t.numpy(), atol=1e-5)
    np.testing.assert_allclose(a_ort, a_t.numpy(), rtol=1e-5)


def test_an_amplitude_head_that_sees_the_motion_starts_as_the_old_one_when_fine_tuned():
    from training.gan.models import adapt_generator_state

    torch.manual_seed(0)
    old_cfg = ModelConfig(num_labels=4)
    p = torch.randn(29, 204)
    p = p / p.norm() * 29**0.5
    old = Generator(old_cfg, p)
    new = Generator(ModelConfig(num_labels=4, amp_from_motion=True), p)
    assert new.amp[0].weight.shape[1] == old.amp[0].weight.shape[1] + old_cfg.gen_channels
    new.load_state_dict(adapt_generator_state(old.state_dict(), new))
    z, s, e = torch.randn(5, 128), torch.tensor([0, 1, 2, 3, 0]), torch.tensor([1, 2, 3, 0, 2])
    (v0, a0), (v1, a1) = old(z, s, e), new(z, s, e)
    torch.testing.assert_close(v1, v0, rtol=0, atol=0)
    torch.testing.assert_close(a1, a0, rtol=0, atol=1e-6)
    new.amp[0].weight.data[:, -old_cfg.gen_channels:] = 1.0  # once trained, the amplitude follows the motion
    assert not torch.allclose(new(z, s, e)[1], a0)


def test_a_critic_that_sees_the_end_move_scores_it_and_fine_tunes_from_an_older_critic():
    from training.gan.models import adapt_critic_state, end_displacement

    _, G, old = _nets(4)
    cfg, _, D = _nets(4, critic_sees_end=True)
    D.set_reference(G.p, -1.0, 0.5, 0.05)
    D.load_state_dict(adapt_critic_state(old.state_dict(), D))
    s, e = torch.randint(0, 4, (6,)), torch.randint(0, 4, (6,))
    v, a = G(torch.randn(6, 128), s, e)
    torch.testing.assert_close(D(v, a, s, e), old(v, a, s, e))  # new inputs start at zero weight
    torch.nn.init.normal_(D.fc[0].weight)
    longer = D(v, a + 1.0, s, e) - D(v, a, s, e)  # the end move scales with the amplitude
    assert float(longer.abs().max()) > 0
    move = end_displacement(G.p, v, a, torch.tensor(-1.0), torch.tensor(0.5))
    twice = end_displacement(G.p, v, a + float(np.log(2.0)) / 0.5, torch.tensor(-1.0), torch.tensor(0.5))
    torch.testing.assert_close(twice, 2 * move)
