"""Baselines of the S2D-Dec paper: PCA-k and dictionary-learning 3DMMs fitted to landmarks, and a
modified Neural3DMM (spiral auto-encoder of the neutral + landmark displacements -> spiral decoder).

Every baseline has ``fit(train FaceData) -> self`` and
``predict(lm_disp (B, 68, 3) mm, neutrals (B, N, 3) mm) -> (B, N, 3)`` dense displacements in mm.
"""

from .dictionary import DL3DMM
from .pca import PCA3DMM

__all__ = ["DL3DMM", "PCA3DMM"]
