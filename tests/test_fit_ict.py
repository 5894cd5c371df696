"""Fit + transfer accuracy on an ICT-FaceKit identity re-meshed (skips without ../shared/data/ict-face).

The benchmark's own measurement (benchmarks.fit.measure) on one re-meshing, animated through the bundle's
own pipeline: ``FaceMotion.generate`` on the identity in the ICT topology (the truth) and on the fitted
face; the error of the fit and the transfer alone must meet the issue's goal.
"""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime.api import FaceMotion


@pytest.fixture(scope="module")
def setup(ict_dir):
    from benchmarks import fit_data

    fm = FaceMotion.load(threads=1)
    ict = fit_data.ICT(ict_dir)
    if len(fm.face.vertices) != len(ict.neutral) or not np.array_equal(fm.face.faces, ict.faces):
        pytest.skip("the bundled face is not in the ICT-FaceKit topology")
    head = fit_data.identity(ict, seed=2)
    animate = fit_data.bundle_animation(fm)

    def through_fit(fitted):
        return fm.generate(list(fit_data.SEQUENCE), mesh=fitted, seed=0, frames=fit_data.FRAMES).vertices

    meshes = fit_data.remeshings(head, ict.faces, ict.landmarks, large=False)
    return fm, ict, head, animate, animate(head), through_fit, meshes


@pytest.mark.parametrize("landmarks", ["points", "auto"])
def test_remeshed_identity_animates_within_the_goal(setup, landmarks):
    from benchmarks.fit import GOALS, measure

    fm, ict, head, animate, truth, through_fit, meshes = setup
    v, f = meshes["holes_cropped"]
    row = measure("holes_cropped", v, f, head, ict, fm.face, fm.landmark_indices, animate, truth,
                  landmarks=landmarks, animate_fitted=through_fit)
    assert row["mean_mm"] <= GOALS["mean_mm"] and row["p95_mm"] <= GOALS["p95_mm"], row
    assert row["vertices"] == len(v) and np.isfinite(row["max_mm"])
