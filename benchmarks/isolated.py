"""Transitions timed in fresh processes (:mod:`benchmarks.children` ``transition``), one per configuration.

Several multi-threaded sessions in one process steal from each other (a session's intra-op workers spin
after each run), so thread counts and graphs are compared here one process each, run one after the other;
each process pauses longer than the spin time between its timed calls (after idle: caches refilled by
the shared host's other work) and reports wall and CPU ms; :func:`back_to_back` times calls without the pause.
"""

from __future__ import annotations

from pathlib import Path

from .measure import _child


def transition_child(models: Path, threads: int, repeats: int, legacy_pools: bool = False,
                     decoder: str | None = None, pause_s: float | None = None, warmup: int | None = None,
                     os_placement: bool = False) -> dict:
    """One configuration in a fresh process; ``pause_s`` (default: the child's 50 ms) before each timed call,
    0 for back-to-back calls; ``warmup`` untimed calls first (default: the child's 2); ``os_placement``: helper
    threads where the OS puts them (:mod:`facemotion_runtime.helper_threads` off)."""
    args = ["transition", "--models", str(models), "--threads", str(threads), "--repeats", str(repeats)]
    args += [] if pause_s is None else ["--pause-s", str(pause_s)]
    args += [] if warmup is None else ["--warmup", str(warmup)]
    args += ["--os-placement"] if os_placement else []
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
    folder with the pre-issue-13 intra-op pools (``"legacy_pools"``) and with the helper threads where the OS
    puts them (``"os_placement"``, the runtime before :mod:`facemotion_runtime.helper_threads`), each
    configuration's process run right after the shipped one's."""
    out: dict = {}
    for graph, models in bundles.items():
        out[graph] = {str(t): transition_child(models, t, repeats) for t in thread_counts}
    if legacy is not None:
        out["os_placement"] = {str(t): transition_child(legacy, t, repeats, os_placement=True) for t in thread_counts}
        out["legacy_pools"] = {str(t): transition_child(legacy, t, repeats, legacy_pools=True) for t in thread_counts}
    return out


BASELINES = ("legacy_pools", "os_placement")  # rows of isolated_transitions that are not a graph


B2B_WARMUP, B2B_REPEATS, B2B_ROUNDS = 20, 40, 3


def back_to_back(models: Path, thread_counts: list[int], repeats: int) -> dict:
    """``{threads: child result}`` of back-to-back calls (no pause: a stream, a batch or a busy server, caches
    warm), one fresh process per thread count, interleaved with the other thread counts' processes
    :data:`B2B_ROUNDS` times and the fastest median of each kept (the shared machine's drift hits each count
    alike; one round's 2-thread median ranged 5.3-6.7 ms on the bundled face). Each process makes
    :data:`B2B_WARMUP` untimed calls first and times at least :data:`B2B_REPEATS`: a pool's second thread takes
    some 10-20 back-to-back calls to settle (its first calls run up to 2x slower), which is not what a stream
    sees."""
    reps = max(int(repeats), B2B_REPEATS)
    runs = [{str(t): transition_child(models, t, reps, pause_s=0.0, warmup=B2B_WARMUP) for t in thread_counts}
            for _ in range(B2B_ROUNDS)]
    return {t: {**min((r[t] for r in runs), key=lambda r: r["median_ms"]), "rounds": B2B_ROUNDS} for t in runs[0]}


def speedups(iso: dict) -> dict:
    """Per graph: 1-thread median over each thread count's median (> 1 = faster than 1 thread)."""
    return {g: {t: rows["1"]["median_ms"] / r["median_ms"] for t, r in rows.items()} for g, rows in iso.items()}
