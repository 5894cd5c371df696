"""Models folder: discovery, sha256/size verification, contracts, sessions and thread defaults."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from facemotion_runtime import threads
from facemotion_runtime.errors import ModelError
from facemotion_runtime.models import MANIFEST, ModelBundle, file_status, find_models_dir
from facemotion_runtime.session import OnnxModel


@pytest.fixture
def models(models, tmp_path):
    """A writable copy of the conftest's stand-in models (these tests tamper with the bundle)."""
    return shutil.copytree(models, tmp_path / "models")


def test_bundle_loads_and_runs(models):
    b = ModelBundle.load(models, threads=1)
    assert b.labels[0] == "neutral" and len(b.labels) == 13
    assert b.decoder._session is None  # lazy
    out = b.decoder.run(None, {"landmark_displacement": np.zeros((3, 68, 3), np.float32)})[0]
    assert out.shape == (3, 162, 3) and b.decoder._session is not None
    assert b.decoder.session.get_session_options().intra_op_num_threads == 1
    assert b.decoder.session.get_providers() == ["CPUExecutionProvider"]


@pytest.mark.parametrize("name", ["decoder.onnx", "generator.onnx", "face.ply"])
def test_missing_file_is_named(models, name):
    (models / name).unlink()
    with pytest.raises(ModelError, match=f"{name} is missing"):
        ModelBundle.load(models)


@pytest.mark.parametrize("name", ["decoder.onnx", "generator.onnx"])
def test_truncated_file_is_named(models, name):
    data = (models / name).read_bytes()
    (models / name).write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match=f"{name} is truncated"):
        ModelBundle.load(models)
    assert file_status(models, name, json.loads((models / MANIFEST).read_text())["files"][name]) == "truncated"


def test_tampered_file_same_size_is_named(models):
    data = bytearray((models / "decoder.onnx").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (models / "decoder.onnx").write_bytes(bytes(data))
    with pytest.raises(ModelError, match="decoder.onnx does not match its sha256"):
        ModelBundle.load(models)


def test_manifest_problems(models):
    manifest = json.loads((models / MANIFEST).read_text())
    manifest["format_version"] = 99
    (models / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="format version 99"):
        ModelBundle.load(models)
    (models / MANIFEST).write_text("{not json")
    with pytest.raises(ModelError, match="unreadable"):
        ModelBundle.load(models)
    (models / MANIFEST).unlink()
    with pytest.raises(ModelError, match="holds no manifest.json"):
        ModelBundle.load(models)


def test_contract_version_and_metadata_mismatch(models):
    manifest = json.loads((models / MANIFEST).read_text())
    meta = manifest["files"]["generator.onnx"]["metadata"]
    meta["format_version"] = "2"
    (models / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelError, match="format version 2"):
        ModelBundle.load(models)
    meta["format_version"] = "1"
    meta["training_command"] = '"edited"'  # manifest no longer mirrors the ONNX metadata
    (models / MANIFEST).write_text(json.dumps(manifest))
    b = ModelBundle.load(models)
    with pytest.raises(ModelError, match="metadata does not match manifest.json"):
        _ = b.generator.session


def test_find_models_dir(models, monkeypatch, tmp_path):
    monkeypatch.setenv("FACEMOTION_MODELS", str(models))
    assert find_models_dir() == models
    with pytest.raises(ModelError, match="holds no manifest.json"):
        find_models_dir(tmp_path / "nowhere")


def test_unknown_provider(models):
    with pytest.raises(ModelError, match="NoSuchExecutionProvider"):
        _ = OnnxModel(models / "decoder.onnx", providers=["NoSuchExecutionProvider"]).session


def test_threads_cgroup_v2(tmp_path):
    (tmp_path / "cpu.max").write_text("150000 100000\n")
    assert threads.cgroup_cpu_limit(tmp_path) == 2
    (tmp_path / "cpu.max").write_text("max 100000\n")
    assert threads.cgroup_cpu_limit(tmp_path) is None
    (tmp_path / "cpu.max").write_text("50000 100000\n")
    assert threads.default_threads(tmp_path) == 1


def test_threads_cgroup_v1(tmp_path):
    d = tmp_path / "cpu,cpuacct"
    d.mkdir()
    (d / "cpu.cfs_quota_us").write_text("300000")
    (d / "cpu.cfs_period_us").write_text("100000")
    assert threads.cgroup_cpu_limit(tmp_path) == 3
    (d / "cpu.cfs_quota_us").write_text("-1")
    assert threads.cgroup_cpu_limit(tmp_path) is None
    assert threads.default_threads(tmp_path) == threads.affinity_cpus()


def test_threads_default_is_min_of_affinity_and_quota(tmp_path, monkeypatch):
    monkeypatch.setattr(threads.os, "sched_getaffinity", lambda pid: set(range(8)))  # 8 CPUs in the mask
    assert threads.default_threads(tmp_path) == 8  # no quota file: the mask
    (tmp_path / "cpu.max").write_text("10000000 100000\n")  # 100 CPUs of quota: the mask wins
    assert threads.default_threads(tmp_path) == 8
    (tmp_path / "cpu.max").write_text("300000 100000\n")  # 3 CPUs of quota: the quota wins
    assert threads.default_threads(tmp_path) == 3
    (tmp_path / "cpu.max").write_text("250000 100000\n")  # 2.5 CPUs rounds up
    assert threads.default_threads(tmp_path) == 3
