"""ARKit-named expression shapes of the procedural face (the names of ICT-FaceKit's expressions).

Each shape is a displacement field (N, 3) mm at weight 1 on the neutral, made procedurally:

* lids (eyeBlink, eyeWide, eyeLook*, part of eyeSquint): the surface is re-evaluated with other lid
  openings, so the lids slide over the eyeball bulge; the blink closes on a line near the lower lid;
* Waters linear muscles: zygomaticus major (mouthSmile), depressor anguli oris (mouthFrown),
  buccinator (mouthDimple), risorius (mouthStretch), levator labii (mouthUpperUp), depressor labii
  (mouthLowerDown), levator labii alaeque nasi (noseSneer), frontalis (browInnerUp, browOuterUp),
  corrugator (browDown), zygomaticus minor / orbicularis oculi (cheekSquint);
* sphincters: orbicularis oris (mouthPucker, mouthFunnel, mouthPress) and oculi (eyeSquint, and the
  skin around a blink);
* smooth regional fields: cheekPuff, mouthLeft/Right, mouthRoll*, mouthShrug*, mouthClose;
* the jaw (jawOpen, jawForward, jawLeft, jawRight): posed as a rotation by :mod:`.jaw`; their
  ``shape_deltas`` rows are the pose at weight 1.

Left (``_L``) is the subject's left (+x); every ``_R`` shape is the exact mirror of its ``_L`` shape.
"""

from __future__ import annotations

import numpy as np

from .features import FaceShape, positions
from .jaw import pose_jaw
from .muscles import gaussian, linear_muscle, smoothstep, sphincter
from .surface import EYE_X, EYE_Y, LID_LOWER, LID_UPPER, MOUTH_Y, Grid, opening_profile

SIDED = ["browDown", "browInnerUp", "browOuterUp", "cheekPuff", "cheekSquint", "eyeBlink", "eyeLookDown",
         "eyeLookIn", "eyeLookOut", "eyeLookUp", "eyeSquint", "eyeWide", "mouthDimple", "mouthFrown",
         "mouthLowerDown", "mouthPress", "mouthSmile", "mouthStretch", "mouthUpperUp", "noseSneer"]
CENTRAL = ["jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose", "mouthFunnel", "mouthLeft",
           "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
           "mouthShrugUpper"]
SHAPE_NAMES = sorted([f"{n}_{s}" for n in SIDED for s in "LR"] + CENTRAL)

# lid openings (upper rise, lower sink; mm at the centre of the left eye) per lid shape
_LIDS = {"eyeBlink": (-2.4, 2.4), "eyeWide": (9.0, 4.2), "eyeLookUp": (7.8, 3.0), "eyeLookDown": (2.8, 4.4),
         "eyeSquint": (LID_UPPER - 0.8, 1.2)}


class _Ctx:
    """What the shape makers need: the neutral, grid, jaw weights and handy masks."""

    def __init__(self, grid: Grid, neutral: np.ndarray, jaw_w: np.ndarray):
        self.grid, self.p, self.jaw = grid, neutral, jaw_w
        self.front = smoothstep(0.1, 0.4, np.cos(grid.theta[grid.col]))
        self.upper = (1 - jaw_w) * self.front
        self.lower = jaw_w * self.front
        self.left = smoothstep(-6.0, 6.0, neutral[:, 0]) * self.front
        self.z0 = float(neutral[:, 2].max())

    def surf(self, x: float, y: float) -> np.ndarray:
        """The neutral surface point nearest to front-view (x, y)."""
        cand = np.flatnonzero(self.front > 0.5)
        d = np.hypot(self.p[cand, 0] - x, self.p[cand, 1] - y) - 0.01 * self.p[cand, 2]
        return self.p[cand[np.argmin(d)]]


def _lids(ctx: _Ctx, up: float, low: float) -> np.ndarray:
    upper = {"L": up, "R": LID_UPPER}
    lower = {"L": low, "R": LID_LOWER}
    return positions(ctx.grid, FaceShape(), upper, lower) - ctx.p


def _left_shapes(ctx: _Ctx) -> dict[str, np.ndarray]:
    p, s = ctx.p, ctx.surf
    corner = s(24.5, MOUTH_Y)
    eye = np.array([EYE_X, EYE_Y, s(EYE_X, EYE_Y + 8)[2] - 6])
    out = {name: _lids(ctx, *lid) for name, lid in _LIDS.items()}
    eye_win = gaussian(p, (EYE_X, EYE_Y), (12.0, 9.0)) * ctx.front
    out["eyeLookIn"] = eye_win[:, None] * np.array([-1.6, 0.0, 0.0])
    out["eyeLookOut"] = eye_win[:, None] * np.array([1.6, 0.0, -0.4])
    out["eyeSquint"] += sphincter(p, eye, (24.0, 18.0), squeeze=(0.05, 0.16), forward=0.6,
                                  mask=smoothstep(EYE_Y + 2, EYE_Y - 4, p[:, 1]) * ctx.left)
    out["mouthSmile"] = linear_muscle(p, corner + np.array([22.0, 32.0, -28.0]), corner, 13.0, cone=45)
    out["mouthFrown"] = linear_muscle(p, corner + np.array([11.0, -30.0, -16.0]), corner, 6.5, cone=40)
    out["mouthDimple"] = linear_muscle(p, corner + np.array([8.0, 8.0, -34.0]), corner, 5.0, cone=35)
    out["mouthStretch"] = linear_muscle(p, corner + np.array([28.0, -10.0, -26.0]), corner, 7.5, cone=40)
    lip_up = s(11.0, MOUTH_Y + 5)
    out["mouthUpperUp"] = linear_muscle(p, lip_up + np.array([4.0, 32.0, -12.0]), lip_up, 5.5, cone=30,
                                        mask=ctx.upper)
    lip_lo = s(11.0, MOUTH_Y - 6)
    out["mouthLowerDown"] = linear_muscle(p, lip_lo + np.array([5.0, -26.0, -10.0]), lip_lo, 5.0, cone=32,
                                          mask=ctx.lower)
    ala = s(14.0, -40.0)
    out["noseSneer"] = linear_muscle(p, ala + np.array([-3.0, 40.0, -14.0]), ala, 5.5, cone=35, reach=1.5)
    brow_in, brow_out, brow_mid = s(16.0, 16.0), s(43.0, 17.0), s(30.0, 18.0)
    above = smoothstep(EYE_Y + 3, EYE_Y + 11, p[:, 1]) * ctx.front
    out["browInnerUp"] = linear_muscle(p, brow_in + np.array([0.0, 55.0, -10.0]), brow_in, 5.5, cone=32,
                                       reach=1.25, mask=above)
    out["browOuterUp"] = linear_muscle(p, brow_out + np.array([-3.0, 55.0, -16.0]), brow_out, 6.5, cone=32,
                                       reach=1.25, mask=above)
    root = s(6.0, 6.0) + np.array([0.0, 0.0, -6.0])
    out["browDown"] = (linear_muscle(p, root, brow_mid, 5.5, cone=40, reach=1.4, mask=above)
                       + gaussian(p, (12.0, 14.0), (12.0, 8.0))[:, None] * np.array([0.0, -2.5, 1.0]) * ctx.left[:, None])
    cheek = s(44.0, -22.0)
    out["cheekSquint"] = linear_muscle(p, cheek + np.array([4.0, 30.0, -14.0]), cheek, 4.5, cone=45, reach=1.5,
                                       mask=smoothstep(EYE_Y + 2, EYE_Y - 6, p[:, 1]))
    puff_w = gaussian(p, (34.0, -54.0), (14.0, 15.0)) * ctx.front * ctx.left * (1 - 0.9 * _lip_band(ctx))
    out["cheekPuff"] = 10.0 * puff_w[:, None] * np.array([0.6, 0.0, 0.8])
    lips = _lip_band(ctx)
    press = lips * ctx.left  # the left half of orbicularis oris presses the lips together and thins them
    out["mouthPress"] = sphincter(p, (0.0, MOUTH_Y), (60.0, 40.0), squeeze=(0.0, 0.3), forward=-1.3, mask=press)
    out["mouthPress"][:, 1] += 1.2 * press * ctx.lower - 0.6 * press * ctx.upper
    out["eyeBlink"] += sphincter(p, eye, (26.0, 20.0), squeeze=(0.03, 0.06), forward=0.3, mask=ctx.left)
    return out


def _lip_band(ctx: _Ctx) -> np.ndarray:
    """1 on the lips (vermilion), fading out around them."""
    x, y = ctx.p[:, 0], ctx.p[:, 1]
    return opening_profile(x, 0.0, 27.0, 0.5) * np.exp(-0.5 * ((y - MOUTH_Y + 0.5) / 7.0) ** 4) * ctx.front


def _central_shapes(ctx: _Ctx, open_delta: np.ndarray) -> dict[str, np.ndarray]:
    p, x, y = ctx.p, ctx.p[:, 0], ctx.p[:, 1]
    centre = np.array([0.0, MOUTH_Y, ctx.surf(0.0, MOUTH_Y)[2]])
    lips = _lip_band(ctx)
    out = {}
    below_nose = smoothstep(-40.0, -48.0, y) * ctx.front * (0.3 + 0.7 * np.exp(-0.5 * ((y - MOUTH_Y) / 9.0) ** 2))
    out["mouthPucker"] = sphincter(p, centre, (44.0, 30.0), squeeze=(0.5, 0.14), forward=10.0, mask=below_nose)
    funnel = sphincter(p, centre, (44.0, 30.0), squeeze=(0.36, 0.0), forward=8.0, mask=below_nose)
    part = opening_profile(x, 0.0, 22.0, 1.0) * np.exp(-0.5 * ((y - MOUTH_Y) / 9.0) ** 2) * ctx.front
    funnel[:, 1] += 3.5 * part * (ctx.upper - ctx.lower)
    funnel[:, 2] += 2.5 * part * lips
    out["mouthFunnel"] = funnel
    side = gaussian(p, (0.0, MOUTH_Y - 2), (20.0, 15.0)) * ctx.front
    out["mouthLeft"] = side[:, None] * np.array([7.5, 0.0, -1.5])
    out["mouthRight"] = side[:, None] * np.array([-7.5, 0.0, -1.5])
    roll_lo = lips * ctx.lower * smoothstep(MOUTH_Y + 1, MOUTH_Y - 4, y)
    roll_up = lips * ctx.upper * smoothstep(MOUTH_Y - 1, MOUTH_Y + 4, y)
    out["mouthRollLower"] = roll_lo[:, None] * np.array([0.0, 2.5, -5.5]) + lips[:, None] * ctx.lower[:, None] * [0, 1.0, 0]
    out["mouthRollUpper"] = roll_up[:, None] * np.array([0.0, -2.0, -4.5]) - lips[:, None] * ctx.upper[:, None] * [0, 0.8, 0]
    chin = gaussian(p, (0.0, -80.0), (24.0, 14.0)) * ctx.lower
    lower_lip = lips * ctx.lower
    out["mouthShrugLower"] = (chin[:, None] * np.array([0.0, 4.0, 1.5])
                              + lower_lip[:, None] * np.array([0.0, 2.5, 2.0]))
    upper_lip = gaussian(p, (0.0, MOUTH_Y + 5), (22.0, 9.0)) * ctx.upper
    out["mouthShrugUpper"] = upper_lip[:, None] * np.array([0.0, 3.0, 1.5])
    close = gaussian(p, (0.0, MOUTH_Y - 4), (32.0, 12.0)) * ctx.front  # undoes jawOpen on the lips
    out["mouthClose"] = -open_delta * close[:, None]
    return out


def build_shapes(grid: Grid, neutral: np.ndarray, jaw_w: np.ndarray, mirror: np.ndarray,
                 open_linear: np.ndarray | None = None):
    """(names, deltas (S, N, 3)) in :data:`SHAPE_NAMES` order; ``open_linear`` is jawOpen's linear part."""
    ctx = _Ctx(grid, neutral, jaw_w)
    one, zero = np.ones(1), np.zeros(1)
    jaw = {"jawOpen": pose_jaw(neutral, jaw_w, one, zero, zero)[0],
           "jawLeft": pose_jaw(neutral, jaw_w, zero, one, zero)[0],
           "jawRight": pose_jaw(neutral, jaw_w, zero, -one, zero)[0],
           "jawForward": pose_jaw(neutral, jaw_w, zero, zero, one)[0]}
    if open_linear is not None:
        jaw["jawOpen"] = jaw["jawOpen"] + open_linear
    shapes = dict(jaw)
    shapes.update(_central_shapes(ctx, jaw["jawOpen"]))
    flip = np.array([-1.0, 1.0, 1.0])
    for name, delta in _left_shapes(ctx).items():
        shapes[f"{name}_L"] = delta
        shapes[f"{name}_R"] = delta[mirror] * flip
    return SHAPE_NAMES, np.stack([shapes[n] for n in SHAPE_NAMES])
