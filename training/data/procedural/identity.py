"""Identity modes of the procedural face: (M, N, 3) displacement fields, one N(0, 1) coefficient each.

The first modes are anatomical: each is the change of the neutral when one :class:`FaceShape`
parameter moves by its standard deviation (face width and height, head depth, jaw width, chin,
nose length / projection / width, brow ridge, lip fullness, cheekbones, eye depth, forehead slope,
mouth width). The rest are smooth random low-frequency fields (a few Gaussian radial bases with
random vector weights, mirrored to keep faces roughly symmetric) from a fixed seed. Each mode is
scaled so one sigma moves the face by a few millimetres; +-3 sigma stays a plausible face.
"""

from __future__ import annotations

import numpy as np

from .features import FaceShape, positions
from .surface import Grid

# (parameter, one standard deviation)
ANATOMICAL = [
    ("width", 0.045), ("height", 0.04), ("depth", 0.035), ("jaw_width", 0.06), ("chin", 2.0),
    ("chin_height", 3.0), ("nose_length", 1.6), ("nose_projection", 0.12), ("nose_width", 0.07),
    ("brow", 1.3), ("lips", 0.3), ("cheeks", 1.8), ("eye_depth", 1.5), ("forehead", 3.0),
    ("mouth_width", 0.06),
]
RANDOM_MODES = 5
SEED = 20261214


def _random_field(neutral: np.ndarray, mirror: np.ndarray, rng: np.random.Generator, rms: float = 1.6):
    centres = neutral[rng.choice(np.flatnonzero(neutral[:, 2] > 20), size=4, replace=False)]
    widths = rng.uniform(30.0, 60.0, size=4)
    vec = rng.normal(size=(4, 3))
    d2 = ((neutral[:, None, :] - centres[None]) ** 2).sum(-1)
    field = (np.exp(-0.5 * d2 / widths[None] ** 2)[..., None] * vec[None]).sum(1)
    sym = field + field[mirror] * np.array([-1.0, 1.0, 1.0])  # mirror-symmetric part
    field = 0.75 * sym + 0.25 * field  # mostly symmetric, a little asymmetry
    return field * rms / np.sqrt((field ** 2).sum(1).mean())


def identity_basis(grid: Grid, neutral: np.ndarray, mirror: np.ndarray) -> np.ndarray:
    """(M, N, 3) identity displacement modes."""
    base = FaceShape()
    modes = []
    for name, sigma in ANATOMICAL:
        moved = positions(grid, base.with_(**{name: getattr(base, name) + sigma}))
        modes.append(moved - neutral)
    rng = np.random.default_rng(SEED)
    modes += [_random_field(neutral, mirror, rng) for _ in range(RANDOM_MODES)]
    return np.stack(modes)
