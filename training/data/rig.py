"""The face-rig interface every data source implements.

A rig is a fixed topology (``neutral`` (N, 3) float64 in **millimetres**, triangle ``faces`` (F, 3)
int64, 68 Multi-PIE ``landmarks`` as vertex indices) with

* an identity space: ``identity_basis`` (M, N, 3) of displacement modes, weighted by N(0, 1)
  coefficients (``subject_neutral(coeffs)``), and
* ARKit-named expression shapes (``shape_names``), posed by :meth:`Rig.expression_deltas` from a
  weight matrix (T, S) in ``shape_names`` order to per-frame displacements (T, N, 3) *on the rig's own
  neutral*. A linear rig blends deltas; a procedural rig may be non-linear (a jaw rotation).

Carrying the deltas onto a subject (deformation transfer) is the synthesiser's job, not the rig's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Rig:
    """A linear blendshape rig; subclasses override :meth:`expression_deltas` for non-linear shapes."""

    name: str
    neutral: np.ndarray
    faces: np.ndarray
    landmarks: np.ndarray
    shape_names: list[str]
    shape_deltas: np.ndarray  # (S, N, 3), linear part of each shape
    identity_basis: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    units: str = "mm"

    @property
    def num_vertices(self) -> int:
        return int(len(self.neutral))

    def shape_index(self, name: str) -> int:
        try:
            return self.shape_names.index(name)
        except ValueError:
            raise KeyError(f"rig '{self.name}' has no shape '{name}'; it has {', '.join(self.shape_names)}") from None

    def weights(self, named: dict[str, float]) -> np.ndarray:
        """A weight vector (S,) from ``{shape name: weight}``."""
        w = np.zeros(len(self.shape_names))
        for k, v in named.items():
            w[self.shape_index(k)] = v
        return w

    def expression_deltas(self, weights: np.ndarray) -> np.ndarray:
        """Displacements (T, N, 3) of the neutral for weights (T, S) (or (S,) -> (N, 3))."""
        w = np.asarray(weights, dtype=np.float64)
        return np.tensordot(w, self.shape_deltas, axes=(-1, 0))

    def subject_neutral(self, coeffs: np.ndarray) -> np.ndarray:
        """The neutral of a subject with identity coefficients (M,) (N(0,1) each)."""
        c = np.asarray(coeffs, dtype=np.float64)
        if len(c) == 0:
            return self.neutral.copy()
        return self.neutral + np.tensordot(c, self.identity_basis[: len(c)], axes=(0, 0))
