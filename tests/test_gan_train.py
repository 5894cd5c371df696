"""Motion3DGAN training: it learns the label-conditioned motions, is deterministic, resumes, runs under torchrun."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from facemotion_runtime import sphere

from training.data.transitions import Transitions
from training.gan.train import TrainConfig, load_checkpoint, load_generator, prepare, train
from training.toy import synthetic_transitions

REPO = Path(__file__).resolve().parents[1]


def _cfg(**kw) -> TrainConfig:
    base = dict(iters=4, batch=16, seed=3, log_every=1, ckpt_every=2)
    base.update(kw)
    return TrainConfig(**base)


def test_prepare_uses_karcher_mean_and_exact_logs():
    ts = synthetic_transitions(num_labels=3, subjects=2, per_pair=2)
    prep = prepare(ts)
    np.testing.assert_allclose(sphere.norm(prep.p), 1.0, atol=1e-12)
    # p is the Karcher mean: the mean tangent vector vanishes
    assert sphere.norm(sphere.log_map(prep.p, ts.unit).mean(axis=0)) < 1e-8
    back = sphere.exp_map(prep.p, prep.v.double().numpy().reshape(ts.unit.shape))
    np.testing.assert_allclose(back, ts.unit, atol=1e-5)
    assert abs(float(prep.a.mean())) < 1e-5 and abs(float(prep.a.std(unbiased=False)) - 1) < 1e-4


@pytest.mark.slow
def test_checkpoint_contents_determinism_and_resume(tmp_path):
    torch.set_num_threads(1)
    ts = synthetic_transitions(num_labels=3, subjects=2, per_pair=2)
    a = train(ts, tmp_path / "a", _cfg(), progress=False)
    b = train(ts, tmp_path / "b", _cfg(), progress=False)
    ca, cb = load_checkpoint(a), load_checkpoint(b)
    for key in ("generator", "config", "model_config", "labels", "p", "prototypes", "amplitude_stats",
                "train_command", "data_source", "wall_time_s"):
        assert key in ca
    assert ca["labels"] == ts.labels and ca["iteration"] == 4
    for k in ca["generator"]:
        torch.testing.assert_close(ca["generator"][k], cb["generator"][k], rtol=0, atol=0)
    # 2 iterations, then resume to 4: the same weights as 4 straight
    train(ts, tmp_path / "c", _cfg(iters=2), progress=False)
    c = train(ts, tmp_path / "c", _cfg(), resume=True, progress=False)
    cc = load_checkpoint(c)
    assert cc["iteration"] == 4
    for k in ca["generator"]:
        torch.testing.assert_close(ca["generator"][k], cc["generator"][k], rtol=0, atol=1e-6)
    assert (tmp_path / "c" / "last.pt").is_file() and (tmp_path / "a" / "train.log").read_text().count("iter") >= 3


@pytest.mark.slow
def test_learns_label_pairs(tmp_path):
    """A short run already maps the label pair to the right end configuration (vs an untrained net)."""
    torch.set_num_threads(1)
    ts = synthetic_transitions(num_labels=3, subjects=3, per_pair=3, seed=1)
    path = train(ts, tmp_path / "r", _cfg(iters=60, batch=32, lr=1e-3, n_critic=1, ckpt_every=10**6), progress=False)
    untrained = train(ts, tmp_path / "u", _cfg(iters=0), progress=False)

    def end_error(ck) -> float:
        g = load_generator(ck)
        z = torch.randn(len(ts), 128, generator=torch.Generator().manual_seed(0))
        with torch.no_grad():
            q, amp = g(z, torch.from_numpy(ts.start), torch.from_numpy(ts.end))
        qq = q.double().numpy() * np.sqrt(amp.double().numpy())[:, None, None, None]
        disp = (np.linalg.norm(qq.reshape(len(ts), 29, -1), axis=-1)[..., None, None] * qq).sum(1) / 29
        true = ts.tracks[:, -1] - ts.tracks[:, 0]
        return float(np.linalg.norm(disp - true, axis=-1).mean())

    assert end_error(path) < 0.5 * end_error(untrained)


def test_trains_from_the_transitions_file_with_float64_numerics(tmp_path):
    """The one Transitions file: saved by the augmentation, read by the GAN; prepare() works in float64."""
    ts = synthetic_transitions(num_labels=3, subjects=2, per_pair=1)
    scaled = Transitions(ts.labels, ts.start, ts.end, ts.tracks, ts.unit, ts.amplitude, ts.subject, ts.origin,
                         ts.prototypes, ts.neutral, ts.centre, {s: 100.0 + i for i, s in enumerate(ts.subjects)})
    back = Transitions.load(scaled.save(tmp_path / "t.npz"))
    assert back.labels == ts.labels and len(back) == len(ts) and back.neutral_scale_mm == 100.5
    assert back.subjects == ["s0", "s1"]
    np.testing.assert_array_equal(back.neutrals, ts.neutrals)
    a, b = prepare(ts), prepare(back)
    assert a.p.dtype == np.float64
    np.testing.assert_array_equal(a.p, b.p)
    torch.testing.assert_close(a.v, b.v, rtol=0, atol=0)
    # the tangent vectors are computed in float64 from the stored float32 SRVFs and only then rounded
    v64 = sphere.log_map(a.p, np.asarray(back.unit, np.float64)).reshape(a.v.shape)
    torch.testing.assert_close(a.v, torch.from_numpy(v64).float(), rtol=0, atol=0)


@pytest.mark.slow
def test_torchrun_two_processes(tmp_path):
    ts = synthetic_transitions(num_labels=3, subjects=2, per_pair=1)
    ts.save(tmp_path / "t.npz")
    env = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{REPO / 'runtime'}", OMP_NUM_THREADS="1")
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", str(port),
           "-m", "training.gan.train", "--transitions", str(tmp_path / "t.npz"), "--out", str(tmp_path / "ddp"),
           "--iters", "3", "--batch", "16"]
    res = subprocess.run(cmd, env=env, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    ck = load_checkpoint(tmp_path / "ddp" / "final.pt")
    assert ck["world_size"] == 2 and ck["iteration"] == 3


def test_nearest_reconstruction_rewards_spread_samples_and_the_plain_l1_does_not():
    """The diversity fix: with the plain L1 (eq. 6) two samples sitting on the pair's median score no worse than
    two samples on the two real motions; the nearest-of-m L1 scores the spread pair 0 and the collapsed one > 0."""
    from training.gan.losses import mode_seeking_ratio, nearest_reconstruction_loss, reconstruction_loss

    g = torch.Generator().manual_seed(0)
    x = torch.randn(2, 29, 204, generator=g) * 0.05  # two real motions of one pair
    xa = torch.tensor([0.5, -0.5])
    spread_v, spread_a = torch.stack([x[0], x[1]])[:, None].expand(2, 2, 29, 204), xa[:, None].expand(2, 2)
    med_v, med_a = x.mean(0)[None, None].expand(2, 2, 29, 204), torch.zeros(2, 2)
    # plain L1, each generated sample against a random real one of the pair (all four combinations on average)
    plain = lambda v, a: np.mean([float(reconstruction_loss(v[i], a[i], x, xa)) for i in range(2)])  # noqa: E731
    assert plain(med_v, med_a) <= plain(spread_v, spread_a) + 1e-6
    assert float(nearest_reconstruction_loss(spread_v, spread_a, x, xa)) == pytest.approx(0.0, abs=1e-7)
    assert float(nearest_reconstruction_loss(med_v, med_a, x, xa)) > 0.1
    z1, z2 = torch.randn(2, 128, generator=g), torch.randn(2, 128, generator=g)
    assert float(mode_seeking_ratio(med_v[0], med_a[0], med_v[1], med_a[1], z1, z2)) == 0.0  # noise ignored
    assert float(mode_seeking_ratio(x, xa, x.flip(0), xa.flip(0), z1, z2)) > 0.1


@pytest.mark.slow
def test_fine_tune_from_a_checkpoint_with_the_diversity_losses(tmp_path):
    torch.set_num_threads(1)
    ts = synthetic_transitions(num_labels=3, subjects=2, per_pair=2)
    base = train(ts, tmp_path / "base", _cfg(), progress=False)
    ck = train(ts, tmp_path / "ft", _cfg(iters=2, rec_samples=3, alpha_div=1.0, init=str(base)), progress=False)
    c = load_checkpoint(ck)
    assert c["iteration"] == 2 and "init from" in c["train_command"]
    assert c["config"]["rec_samples"] == 3 and "ms_ratio" in c["history"][-1]
    zero = train(ts, tmp_path / "z", _cfg(iters=0, init=str(base)), progress=False)  # 0 steps: the base's weights
    for k, v in load_checkpoint(base)["generator"].items():
        torch.testing.assert_close(load_checkpoint(zero)["generator"][k], v, rtol=0, atol=0)


def test_label_classifier_learns_the_pairs_and_its_loss_points_to_the_right_label():
    from training.gan.aux_classifier import fit_label_classifier, label_loss
    from training.gan.models import ModelConfig

    torch.set_num_threads(1)
    ts = synthetic_transitions(num_labels=4, subjects=3, per_pair=2)
    prep = prepare(ts)
    cfg = ModelConfig(num_labels=len(ts.labels))
    clf, acc = fit_label_classifier(prep.v, prep.a, prep.start, prep.end, cfg, seed=0, steps=300)
    assert acc > 0.9  # chance is 1/16
    assert not any(p.requires_grad for p in clf.parameters())  # frozen for the GAN
    again, acc2 = fit_label_classifier(prep.v, prep.a, prep.start, prep.end, cfg, seed=0, steps=300)
    assert acc2 == acc  # deterministic from the seed
    right = float(label_loss(clf, prep.v, prep.a, prep.start, prep.end))
    wrong = float(label_loss(clf, prep.v, prep.a, prep.start, (prep.end + 1) % len(ts.labels)))
    assert right < 0.5 < wrong


@pytest.mark.slow
def test_the_label_term_is_trained_saved_and_kept_on_resume(tmp_path):
    torch.set_num_threads(1)
    ts = synthetic_transitions(num_labels=3, subjects=2, per_pair=2)
    cfg = _cfg(iters=4, ckpt_every=2, alpha_cls=1.0, cls_steps=50, rec_samples=2)
    ck = load_checkpoint(train(ts, tmp_path / "a", cfg, progress=False))
    assert ck["label_classifier"] is not None and 0 <= ck["label_classifier_train_accuracy"] <= 1
    assert all("cls" in h for h in ck["history"])
    half = _cfg(iters=2, ckpt_every=2, alpha_cls=1.0, cls_steps=50, rec_samples=2)
    train(ts, tmp_path / "b", half, progress=False)
    resumed = load_checkpoint(train(ts, tmp_path / "b", cfg, resume=True, progress=False))
    for k, v in ck["label_classifier"].items():
        torch.testing.assert_close(resumed["label_classifier"][k], v, rtol=0, atol=0)
    off = load_checkpoint(train(ts, tmp_path / "c", _cfg(iters=1), progress=False))
    assert off["label_classifier"] is None and "cls" not in off["history"][-1]
