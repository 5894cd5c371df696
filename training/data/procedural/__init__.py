"""Our own procedural face rig (no external data): the face that feeds every shipped model.

``make_rig()`` returns a :class:`ProceduralRig` (a :class:`training.data.rig.Rig`): a ~5,000-vertex
head in mm with eye openings and a lip slit, 68 Multi-PIE landmarks, identity modes, and ARKit-named
expression shapes made by muscle models and a hinged jaw. Modules: :mod:`.surface` (grid, slits,
topology), :mod:`.features` (facial features, identity parameters), :mod:`.identity`,
:mod:`.landmarks`, :mod:`.muscles` (Waters linear and sphincter muscles), :mod:`.jaw`,
:mod:`.expressions`, :mod:`.face_rig`.
"""

from .face_rig import ProceduralRig, make_rig

__all__ = ["ProceduralRig", "make_rig"]
