"""Fit + transfer accuracy on an ICT-FaceKit identity re-meshed (skips without ../shared/data/ict-face).

The benchmark's own measurement (benchmarks.fit.measure) on one re-meshing, with the ICT rig as the
template animation: the error of the fit and the transfer alone must meet the issue's goal.
"""

from __future__ import annotations

import numpy as np
from facemotion_runtime.mesh_io import Mesh


def test_remeshed_identity_animates_within_the_goal(ict_dir):
    from benchmarks import fit_data
    from benchmarks.fit import GOALS, measure

    ict = fit_data.ICT(ict_dir)
    head = fit_data.identity(ict, seed=2)
    animate = fit_data.rig_animation(ict)
    v, f = fit_data.remeshings(head, ict.faces, ict.landmarks, large=False)["holes_cropped"]
    row = measure("holes_cropped", v, f, head, ict, Mesh(ict.neutral, ict.faces), ict.landmarks, animate,
                  animate(head))
    assert row["mean_mm"] <= GOALS["mean_mm"] and row["p95_mm"] <= GOALS["p95_mm"], row
    assert row["vertices"] == len(v) and np.isfinite(row["max_mm"])
