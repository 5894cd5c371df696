"""S2D-Dec training: error goes down, checkpoints, resume, determinism, DDP under torchrun."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from training.s2d.checkpoint import load_checkpoint, load_decoder
from training.s2d.train import TrainConfig, predict, prepare_arrays, split_indices, train_s2d
from training.toy import linear_toy_data

ROOT = Path(__file__).resolve().parents[1]
SMALL = {"channels": (32, 16, 16, 8), "levels": 3, "progress": False}


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path / "cache"))


@pytest.fixture(scope="module")
def data():
    return linear_toy_data()


def log_epochs(path: Path) -> list[dict[str, float]]:
    rows = []
    for line in path.read_text().splitlines():
        if line.startswith("epoch"):
            tok = line.split()
            rows.append({tok[i]: float(tok[i + 1]) for i in range(0, len(tok) - 1, 2)})
    return rows


def test_prepare_and_split(data):
    arr = prepare_arrays(data, frame_step=2)
    assert arr.landmark_disp.shape == (len(data.takes) * 10, 68, 3)
    assert arr.disp.shape == (len(data.takes) * 10, data.num_vertices, 3)
    np.testing.assert_array_equal(arr.landmark_disp, arr.disp[:, data.landmarks])
    t0 = data.takes[0]
    np.testing.assert_allclose(arr.disp[1], t0.vertices[2] - data.neutrals[t0.subject])
    tr, va = split_indices(arr.groups, 0.25, "subject", seed=0)
    assert set(arr.groups[tr]).isdisjoint(arr.groups[va]) and len(set(arr.groups[va])) == 1
    tr2, va2 = split_indices(arr.groups, 0.25, "random", seed=0)
    assert len(va2) == round(0.25 * len(arr.groups)) and len(set(tr2) | set(va2)) == len(arr.groups)


def test_training_reduces_error_and_checkpoint(data, tmp_path):
    out = tmp_path / "run"
    best = train_s2d(data, TrainConfig(out=str(out), epochs=6, **SMALL))
    assert best == out / "best.pt" and (out / "last.pt").is_file()
    rows = log_epochs(out / "train.log")
    assert len(rows) == 6
    arr = prepare_arrays(data)
    _, va = split_indices(arr.groups, 0.1, "subject", seed=0)
    zero_mm = float(np.linalg.norm(arr.disp[va], axis=-1).mean())
    assert rows[-1]["val_mm"] < 0.7 * rows[0]["val_mm"]
    assert min(r["val_mm"] for r in rows) < 0.6 * zero_mm  # far better than predicting no motion
    ck = load_checkpoint(best)
    for key in ("state_dict", "config", "hierarchy", "topology_hash", "num_vertices", "landmarks", "neutral",
                "faces", "units", "train_command", "data_source", "val_mm"):
        assert key in ck, key
    assert ck["units"] == "mm" and ck["num_vertices"] == data.num_vertices and ck["data_source"] == "toy:half-sphere"
    assert ck["config"]["channels"] == [32, 16, 16, 8] and ck["config"]["spiral_length"] == 9
    assert ck["val_mm"] == pytest.approx(min(r["val_mm"] for r in rows), abs=1e-4)
    dec = load_decoder(best)
    pred = predict(dec, arr.landmark_disp[va])
    assert pred.shape == arr.disp[va].shape and pred.dtype == np.float32
    assert np.linalg.norm(pred - arr.disp[va], axis=-1).mean() == pytest.approx(ck["val_mm"], rel=1e-4)


def test_deterministic_and_resume_continues_identically(data, tmp_path):
    cfg = {"epochs": 3, "val_split": "random", **SMALL}
    train_s2d(data, TrainConfig(out=str(tmp_path / "a"), **cfg))
    train_s2d(data, TrainConfig(out=str(tmp_path / "b"), **cfg))
    train_s2d(data, TrainConfig(out=str(tmp_path / "c"), **{**cfg, "epochs": 1}))
    train_s2d(data, TrainConfig(out=str(tmp_path / "c"), resume=True, **cfg))
    sa, sb, sc = (load_checkpoint(tmp_path / r / "last.pt") for r in "abc")
    assert sc["epoch"] == 2 and len(log_epochs(tmp_path / "c" / "train.log")) == 3
    for k, v in sa["state_dict"].items():
        torch.testing.assert_close(sb["state_dict"][k], v, rtol=0, atol=0)
        torch.testing.assert_close(sc["state_dict"][k], v, rtol=0, atol=0)
    other = train_s2d(data, TrainConfig(out=str(tmp_path / "d"), seed=1, **cfg))
    sd = load_checkpoint(other.parent / "last.pt")
    assert not torch.equal(sd["state_dict"]["fc.weight"], sa["state_dict"]["fc.weight"])


def test_stopped_cosine_run_resumes_identically(data, tmp_path, monkeypatch):
    # the cosine rate was a numpy float in the optimizer state, which the safe checkpoint loader refused
    import training.s2d.train as T

    cfg = {"epochs": 3, "val_split": "random", "schedule": "cosine", **SMALL}
    train_s2d(data, TrainConfig(out=str(tmp_path / "a"), **cfg))
    calls, evaluate = [], T.evaluate_mm

    def stop_in_the_second_epoch(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return evaluate(*a, **k)

    monkeypatch.setattr(T, "evaluate_mm", stop_in_the_second_epoch)
    with pytest.raises(KeyboardInterrupt):
        train_s2d(data, TrainConfig(out=str(tmp_path / "c"), **cfg))
    monkeypatch.setattr(T, "evaluate_mm", evaluate)
    assert load_checkpoint(tmp_path / "c" / "last.pt")["epoch"] == 0
    train_s2d(data, TrainConfig(out=str(tmp_path / "c"), resume=True, **cfg))
    sa, sc = (load_checkpoint(tmp_path / r / "last.pt") for r in "ac")
    assert sc["epoch"] == 2 and len(log_epochs(tmp_path / "c" / "train.log")) == 3
    assert type(sc["optimizer"]["param_groups"][0]["lr"]) is float
    for k, v in sa["state_dict"].items():
        torch.testing.assert_close(sc["state_dict"][k], v, rtol=0, atol=0)


def test_loss_ablation_modes_train(data, tmp_path):
    for mode in ("dr", "dr+pr"):
        train_s2d(data, TrainConfig(out=str(tmp_path / mode), epochs=1, loss=mode, **SMALL))
        row = log_epochs(tmp_path / mode / "train.log")[0]
        assert (row["pr"] == 0.0) == (mode == "dr")
        if mode == "dr+pr":  # unweighted L_pr equals L_dr
            assert row["pr"] == pytest.approx(row["dr"], rel=1e-4)


@pytest.mark.slow
def test_ddp_torchrun_two_processes(data, tmp_path):
    npz = data.save(tmp_path / "toy.npz")
    out = tmp_path / "ddp"
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{ROOT / 'runtime'}", "OMP_NUM_THREADS": "1",
           "FACEMOTION_CACHE": str(tmp_path / "cache")}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "training.s2d.train", "--data", str(npz), "--out", str(out), "--epochs", "2", "--no-progress"]
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=90)
    assert res.returncode == 0, res.stderr[-3000:]
    rows = log_epochs(out / "train.log")
    assert len(rows) == 2  # rank 0 alone writes the log
    assert rows[1]["val_mm"] < rows[0]["val_mm"]
    ck = load_checkpoint(out / "best.pt")
    assert ck["train_command"].startswith("torchrun --nproc_per_node 2 -m training.s2d.train --data")
    assert load_decoder(out / "best.pt").num_vertices == data.num_vertices


def test_cosine_schedule_decays_from_lr_to_a_hundredth_and_constant_stays():
    from training.s2d.train import TrainConfig, learning_rate

    cos = TrainConfig(lr=1e-3, epochs=10, schedule="cosine")
    rates = [learning_rate(cos, e) for e in np.linspace(0, 10, 41)]
    assert rates[0] == pytest.approx(1e-3) and rates[-1] == pytest.approx(1e-5)
    assert all(a > b for a, b in zip(rates, rates[1:]))  # strictly decreasing
    assert learning_rate(cos, 5.0) == pytest.approx(0.5 * (1e-3 + 1e-5))
    assert learning_rate(TrainConfig(lr=1e-3, schedule="constant"), 7.3) == 1e-3
    timed = TrainConfig(lr=1e-3, epochs=100, schedule="cosine", max_minutes=10.0)  # the budget ends first
    assert learning_rate(timed, 1.0, minutes=5.0) == pytest.approx(learning_rate(cos, 5.0))
    assert learning_rate(timed, 1.0, minutes=12.0) == pytest.approx(1e-5)
    assert learning_rate(timed, 50.0, minutes=1.0) == pytest.approx(learning_rate(cos, 5.0))
    with pytest.raises(ValueError, match="schedule"):
        learning_rate(TrainConfig(schedule="step"), 1.0)
