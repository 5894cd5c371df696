"""Shared test fixtures: repo paths and the ICT-FaceKit folder in ../shared (skipped where absent)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ICT_DIR = Path(os.environ.get("FACEMOTION_ICT", REPO.parent / "shared" / "data" / "ict-face"))


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def ict_dir() -> Path:
    if not (ICT_DIR / "neutral.obj").is_file():
        pytest.skip(f"ICT-FaceKit data not found at {ICT_DIR} (it lives in ../shared/data/ict-face)")
    return ICT_DIR


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """The stand-in models folder (tests/_standins.py), built once per session; read-only."""
    from _standins import cached_models

    return cached_models(tmp_path_factory)


@pytest.fixture(scope="module")
def fm(models):
    """A FaceMotion on the stand-in models, one thread (a test module may define its own)."""
    from facemotion_runtime import FaceMotion

    return FaceMotion.load(models, threads=1)


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep caches out of the user's home unless a test or CI sets FACEMOTION_CACHE itself."""
    if "FACEMOTION_CACHE" not in os.environ:
        monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path_factory.getbasetemp() / "facemotion-cache"))
