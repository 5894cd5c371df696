"""Expression recipes: each label as apex weights of ARKit blendshapes.

A recipe maps ARKit shape names to apex weights in [0, 1]. A name without a side (``"mouthSmile"``)
means both ``_L`` and ``_R`` halves on rigs that split it (ICT-FaceKit and our procedural rig do), so the
recipes read as the expression does. :func:`recipe_weights` turns a recipe into a weight vector in a
rig's ``shape_names`` order, warning about (and skipping) shapes the rig lacks; :func:`mirror` swaps
left and right (``mouth_side`` goes left or right per subject).

CoMA-like labels approximate the 12 CoMA expressions (plus neutral); emotions follow FACS action units
(AU -> ARKit: AU1 browInnerUp, AU2 browOuterUp, AU4 browDown, AU5 eyeWide, AU6 cheekSquint, AU7
eyeSquint, AU9 noseSneer, AU10 mouthUpperUp, AU12 mouthSmile, AU15 mouthFrown, AU16 mouthLowerDown,
AU17 mouthShrugLower, AU20 mouthStretch, AU23/24 mouthPress, AU26 jawOpen).
"""

from __future__ import annotations

import warnings

import numpy as np

from .rig import Rig

COMA_LABELS = ["neutral", "bareteeth", "cheeks_in", "eyebrow", "high_smile", "lips_back", "lips_up",
               "mouth_down", "mouth_extreme", "mouth_middle", "mouth_open", "mouth_side", "mouth_up"]
EMOTION_LABELS = ["neutral", "angry", "disgust", "fear", "happy", "sad", "surprise"]

Recipe = dict[str, float]

COMA_RECIPES: dict[str, Recipe] = {
    "neutral": {},
    "bareteeth": {"mouthUpperUp": 0.85, "mouthLowerDown": 0.85, "mouthStretch": 0.5, "jawOpen": 0.08},
    "cheeks_in": {"mouthPucker": 0.55, "mouthRollLower": 0.5, "mouthRollUpper": 0.35, "mouthFunnel": 0.2},
    "eyebrow": {"browInnerUp": 0.9, "browOuterUp": 0.9, "eyeWide": 0.3},
    "high_smile": {"mouthSmile": 1.0, "cheekSquint": 0.7, "eyeSquint": 0.45, "jawOpen": 0.12},
    "lips_back": {"mouthStretch": 0.8, "mouthPress": 0.6, "mouthDimple": 0.3},
    "lips_up": {"mouthUpperUp": 0.8, "mouthShrugUpper": 0.5, "noseSneer": 0.35},
    "mouth_down": {"mouthFrown": 1.0, "mouthLowerDown": 0.35, "mouthStretch": 0.25},
    "mouth_extreme": {"jawOpen": 1.0, "mouthStretch": 0.6, "mouthLowerDown": 0.5, "mouthUpperUp": 0.35},
    "mouth_middle": {"mouthPucker": 0.9, "mouthFunnel": 0.45, "mouthShrugUpper": 0.2},
    "mouth_open": {"jawOpen": 0.65, "mouthLowerDown": 0.2},
    "mouth_side": {"mouthLeft": 0.9, "jawLeft": 0.3},  # mirrored to the right for some subjects
    "mouth_up": {"mouthShrugLower": 0.9, "mouthShrugUpper": 0.5, "mouthPress": 0.3},
}

EMOTION_RECIPES: dict[str, Recipe] = {
    "neutral": {},
    # AU4 + AU5 + AU7 + AU23/24
    "angry": {"browDown": 0.9, "eyeWide": 0.25, "eyeSquint": 0.5, "mouthPress": 0.6, "noseSneer": 0.25},
    # AU9 + AU10 + AU15 + AU16 (+ AU4)
    "disgust": {"noseSneer": 0.9, "mouthUpperUp": 0.6, "mouthFrown": 0.4, "mouthLowerDown": 0.3, "browDown": 0.3},
    # AU1 + AU2 + AU4 + AU5 + AU7 + AU20 + AU26
    "fear": {"browInnerUp": 0.85, "browOuterUp": 0.4, "browDown": 0.35, "eyeWide": 0.8, "eyeSquint": 0.15,
             "mouthStretch": 0.7, "jawOpen": 0.3},
    # AU6 + AU12
    "happy": {"cheekSquint": 0.7, "eyeSquint": 0.3, "mouthSmile": 0.9},
    # AU1 + AU4 + AU15 (+ AU17)
    "sad": {"browInnerUp": 0.8, "browDown": 0.45, "mouthFrown": 0.8, "mouthShrugLower": 0.3},
    # AU1 + AU2 + AU5 + AU26
    "surprise": {"browInnerUp": 0.9, "browOuterUp": 0.9, "eyeWide": 0.8, "jawOpen": 0.5},
}


def resolve(rig: Rig, name: str) -> list[str]:
    """The rig shapes a recipe name stands for: itself, or its ``_L``/``_R`` halves; [] if none."""
    if name in rig.shape_names:
        return [name]
    halves = [name + s for s in ("_L", "_R") if name + s in rig.shape_names]
    return halves


def expand(rig: Rig, recipe: Recipe, warn: bool = True) -> Recipe:
    """A recipe in the rig's own shape names (sides split), skipping (with a warning) missing shapes."""
    out: Recipe = {}
    for name, w in recipe.items():
        shapes = resolve(rig, name)
        if not shapes and warn:
            warnings.warn(f"rig '{rig.name}' has no shape '{name}' (nor '{name}_L'/'{name}_R'); "
                          "the recipe skips it", stacklevel=3)
        for s in shapes:
            out[s] = out.get(s, 0.0) + float(w)
    return out


def recipe_weights(rig: Rig, recipe: Recipe, warn: bool = True) -> np.ndarray:
    """Apex weights (S,) in ``rig.shape_names`` order for a recipe."""
    return rig.weights(expand(rig, recipe, warn=warn))


def mirror_name(name: str) -> str:
    """``mouthLeft`` <-> ``mouthRight``, ``browDown_L`` <-> ``browDown_R``."""
    for a, b in (("_L", "_R"), ("Left", "Right")):
        if name.endswith(a):
            return name[: -len(a)] + b
        if name.endswith(b):
            return name[: -len(b)] + a
    return name


def mirror(recipe: Recipe) -> Recipe:
    """The recipe with left and right swapped."""
    return {mirror_name(k): v for k, v in recipe.items()}


def recipes_for(labels: list[str]) -> dict[str, Recipe]:
    """The recipe of each label, from the CoMA-like or emotion sets (raises KeyError for unknown labels)."""
    table = {**EMOTION_RECIPES, **COMA_RECIPES}
    missing = [lab for lab in labels if lab not in table]
    if missing:
        raise KeyError(f"no recipe for labels {missing}; known: {sorted(table)}")
    return {lab: table[lab] for lab in labels}
