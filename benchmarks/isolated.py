"""Transitions timed in fresh processes (:mod:`benchmarks.children` ``transition``), one per configuration.

Several multi-threaded sessions in one process steal from each other (a session's intra-op workers spin
after each run), so thread counts and graphs are compared here one process each, run one after the other;
each process pauses longer than the spin time between its timed calls and reports wall and CPU ms.
"""

from __future__ import annotations

from pathlib import Path

from .measure import _child


def transition_child(models: Path, threads: int, repeats: int, legacy_pools: bool = False,
                     decoder: str | None = None) -> dict:
    args = ["transition", "--models", str(models), "--threads", str(threads), "--repeats", str(repeats)]
    return _child(args + (["--legacy-pools"] if legacy_pools else []) + (["--decoder", decoder] if decoder else []))


def decoder_kinds(models: Path) -> list[str]:
    """The decoder kinds a models folder's manifest declares (``decoders.kinds``; none for one-decoder bundles)."""
    import json

    spec = json.loads((models / "manifest.json").read_text()).get("decoders") or {}
    return sorted(spec.get("kinds") or [])


def default_kind(models: Path) -> str:
    """The decoder kind a models folder uses by default (``s2d`` for one-decoder bundles)."""
    import json

    spec = json.loads((models / "manifest.json").read_text()).get("decoders") or {}
    return str(spec.get("default", "s2d"))


def kind_transitions(models: Path, thread_counts: list[int], repeats: int) -> dict:
    """``{kind: {threads: child result}}`` for every decoder kind the bundle declares."""
    return {k: {str(t): transition_child(models, t, repeats, decoder=k) for t in thread_counts}
            for k in decoder_kinds(models)}


def isolated_transitions(bundles: dict[str, Path], thread_counts: list[int], repeats: int,
                         legacy: Path | None = None) -> dict:
    """``{graph: {threads: child result}}`` for each models folder in ``bundles``; with ``legacy``, also that
    folder with the pre-issue-13 intra-op pools (``"legacy_pools"``)."""
    out: dict = {}
    for graph, models in bundles.items():
        out[graph] = {str(t): transition_child(models, t, repeats) for t in thread_counts}
    if legacy is not None:
        out["legacy_pools"] = {str(t): transition_child(legacy, t, repeats, legacy_pools=True) for t in thread_counts}
    return out


def speedups(iso: dict) -> dict:
    """Per graph: 1-thread median over each thread count's median (> 1 = faster than 1 thread)."""
    return {g: {t: rows["1"]["median_ms"] / r["median_ms"] for t, r in rows.items()} for g, rows in iso.items()}
