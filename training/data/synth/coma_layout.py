"""Writing :class:`FaceData` in CoMA's on-disk layout.

``root/<subject>/<label>/<label>.<frame:06d>.ply`` (binary PLY through trimesh, vertices in file order,
with the faces), frames numbered from 0, in the units named in ``root/units.txt`` (default ``m``, like
CoMA; facemotion's millimetres are divided by 1000). ``root/takes.json`` lists each take's subject,
label, frame count and apex; ``root/landmarks.json`` the 68 landmark indices (``multi_pie_68``). Only ``kind="expression"`` takes are written (CoMA has no transitions).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from facemotion_runtime.errors import OutputError
from facemotion_runtime.mesh_io import write_mesh
from facemotion_runtime.units import UNITS
from tqdm.auto import tqdm

from ..dataset import FaceData


def write_coma_layout(data: FaceData, root: str | os.PathLike, units: str = "m", progress: bool = True) -> Path:
    """Write every expression take as a CoMA-style PLY folder; returns ``root``."""
    if units not in UNITS:
        raise OutputError(f"units {units!r} unknown; use one of {', '.join(UNITS)}")
    root = Path(root)
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create {root} ({exc}); choose a writable folder") from None
    scale = 1.0 / UNITS[units]
    takes = [t for t in data.takes if t.kind == "expression"]
    meta = []
    seen: set[tuple[str, str]] = set()
    total = sum(len(t.vertices) for t in takes)
    with tqdm(total=total, desc="writing PLY", unit="frame", disable=not progress) as bar:
        for take in takes:
            if (take.subject, take.label) in seen:
                raise OutputError(f"two takes of {take.subject}/{take.label}; CoMA's layout holds one each")
            seen.add((take.subject, take.label))
            folder = root / take.subject / take.label
            folder.mkdir(parents=True, exist_ok=True)
            for i, frame in enumerate(take.vertices):
                write_mesh(folder / f"{take.label}.{i:06d}.ply", np.asarray(frame, np.float64) * scale, data.faces)
                bar.update()
            meta.append({"subject": take.subject, "label": take.label, "frames": len(take.vertices),
                         "apex": take.apex})
    (root / "units.txt").write_text(units + "\n")
    (root / "landmarks.json").write_text(json.dumps({"multi_pie_68": np.asarray(data.landmarks).tolist()}))
    (root / "takes.json").write_text(json.dumps({"source": data.source, "takes": meta}, indent=1))
    return root
