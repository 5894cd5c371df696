"""Fit + transfer accuracy on ICT-FaceKit identities re-meshed (skips without ../shared/data/ict-face).

The benchmark's own measurement (benchmarks.fit.measure) on one re-meshing (holes and a cropped back),
animated through the bundle's own pipeline: ``FaceMotion.generate`` on the identity in the ICT topology
(the truth) and on the fitted face. With landmarks the error must meet the issue's goal; without, the
automatic alignment must either meet it or say it is unsure (and how to give landmarks).
"""

from __future__ import annotations

import numpy as np
import pytest
from facemotion_runtime.api import FaceMotion


@pytest.fixture(scope="module")
def fm(ict_dir):
    from benchmarks import fit_data

    fm = FaceMotion.load(threads=1)
    ict = fit_data.ICT(ict_dir)
    if len(fm.face.vertices) != len(ict.neutral) or not np.array_equal(fm.face.faces, ict.faces):
        pytest.skip("the bundled face is not in the ICT-FaceKit topology")
    return fm


def _measure(fm, ict_dir, seed: int, landmarks: str) -> dict:
    from benchmarks import fit_data
    from benchmarks.fit import measure

    ict = fit_data.ICT(ict_dir)
    head = fit_data.identity(ict, seed=seed)
    animate = fit_data.bundle_animation(fm)

    def through_fit(fitted):
        return fm.generate(list(fit_data.SEQUENCE), mesh=fitted, seed=0, frames=fit_data.FRAMES).vertices

    v, f = fit_data.remeshings(head, ict.faces, ict.landmarks, large=False)["holes_cropped"]
    row = measure("holes_cropped", v, f, head, ict, fm.face, fm.landmark_indices, animate, animate(head),
                  landmarks=landmarks, animate_fitted=through_fit)
    assert row["vertices"] == len(v) and np.isfinite(row["max_mm"])
    return row


def _met(row: dict) -> bool:
    from benchmarks.fit import GOALS

    return row["mean_mm"] <= GOALS["mean_mm"] and row["p95_mm"] <= GOALS["p95_mm"]


def test_with_landmarks_a_remeshed_identity_animates_within_the_goal(fm, ict_dir):
    row = _measure(fm, ict_dir, 2, "points")
    assert _met(row), row


@pytest.mark.parametrize("seed", [1, 2])
def test_without_landmarks_the_goal_is_met_or_the_fit_says_it_is_unsure(fm, ict_dir, seed):
    row = _measure(fm, ict_dir, seed, "auto")
    said = [w for w in row["warnings"] if "automatic alignment is unsure" in w]
    assert _met(row) or (row["unsure"] and said and "--landmarks FILE" in said[0]), row
    assert row["unsure"] == bool(said)
    if seed == 1:  # a head near the template's: sure, and within the goal
        assert _met(row) and not row["unsure"], row
