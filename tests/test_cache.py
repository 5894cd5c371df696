"""One cache-root helper: $FACEMOTION_CACHE, an empty value counts as unset."""

from __future__ import annotations

from pathlib import Path

from training.cache import cache_root


def test_cache_root_follows_the_variable(monkeypatch, tmp_path):
    monkeypatch.setenv("FACEMOTION_CACHE", str(tmp_path / "c"))
    assert cache_root() == tmp_path / "c"
    assert cache_root("s2d_eval", "results") == tmp_path / "c" / "s2d_eval" / "results"
    assert not (tmp_path / "c").exists()
    assert cache_root("rigs", create=True).is_dir()


def test_empty_or_unset_variable_means_the_default_folder(monkeypatch):
    default = Path.home() / ".cache" / "facemotion"
    monkeypatch.setenv("FACEMOTION_CACHE", "")
    assert cache_root() == default and cache_root("gan") == default / "gan"
    monkeypatch.delenv("FACEMOTION_CACHE")
    assert cache_root() == default
