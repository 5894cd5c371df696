"""The S2D-Dec evaluation's per-rig results, cached so runs of different rigs (separate processes) merge.

Each rig's results are pickled under ``<cache>/s2d_eval/state_<rig>.pkl`` with a fingerprint of the
evaluation settings; :func:`merged_state` adds the cached rigs run with the same settings.
"""

from __future__ import annotations

from pathlib import Path

from facemotion_runtime._atomic import atomic_path

from training.cache import cache_root


def _fingerprint(settings: dict) -> str:
    import hashlib
    import json

    keep = {k: v for k, v in settings.items() if k not in ("rigs", "command", "max_folds", "extras_rig", "notes")}
    return hashlib.sha256(json.dumps(keep, sort_keys=True, default=str).encode()).hexdigest()[:12]


def state_dir() -> Path:
    return cache_root("s2d_eval")


def save_rig_states(state: dict) -> None:
    """Pickle each rig's results to the cache, so per-rig runs (in parallel processes) merge."""
    import pickle

    fp = _fingerprint(state["settings"])
    for rig in state["results"]:
        part = {k: {rig: state[k].get(rig)} for k in ("results", "stats", "info", "mesh")}
        part["settings"], part["fingerprint"] = state["settings"], fp
        path = state_dir() / f"state_{rig}.pkl"
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            pickle.dump(part, f)


def merged_state(state: dict, rigs: tuple[str, ...] = ("ours", "ict")) -> dict:
    """``state`` plus the cached results of other rigs run with the same settings."""
    import pickle

    fp = _fingerprint(state["settings"])
    out = {k: dict(state.get(k, {})) for k in ("results", "stats", "info", "mesh")}
    out["settings"], out["commands"] = state["settings"], {}
    for rig in rigs:
        path = state_dir() / f"state_{rig}.pkl"
        if rig in out["results"] or not path.is_file():
            continue
        with open(path, "rb") as f:
            part = pickle.load(f)
        if _fingerprint(part["settings"]) != fp:
            continue
        for k in ("results", "stats", "info", "mesh"):
            out[k][rig] = part[k][rig]
        out["commands"][rig] = part["settings"].get("command", "")
    return out
