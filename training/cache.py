"""Where checkpoints, caches and generated data live: ``$FACEMOTION_CACHE``, default ``~/.cache/facemotion``.

An empty ``FACEMOTION_CACHE`` counts as unset (the default folder), never as the working directory.
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_root(*parts: str, create: bool = False) -> Path:
    """``$FACEMOTION_CACHE`` (or ``~/.cache/facemotion``) joined with ``parts``; ``create`` makes the folder."""
    root = Path(os.environ.get("FACEMOTION_CACHE") or Path.home() / ".cache" / "facemotion")
    path = root.joinpath(*parts)
    if create:
        path.mkdir(parents=True, exist_ok=True)
    return path
