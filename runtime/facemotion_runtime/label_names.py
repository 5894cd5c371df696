"""Other names for expression labels: the VRM expression presets.

VRM avatars (VRM 1.0 ``expressions.preset``) name five emotions; the default generator knows them as:

=============  ==============  ==========================================================================
VRM preset     facemotion      why
=============  ==============  ==========================================================================
``happy``      ``happy``       the synthesiser's emotion of that name
``angry``      ``angry``       likewise
``sad``        ``sad``         likewise
``surprised``  ``surprise``    likewise
``relaxed``    ``high_smile``  a content smile; CoMA's smile (mouthSmile, cheekSquint, eyeSquint) is the
                               closest label (``happy`` is taken by its own preset)
``neutral``    ``neutral``     the rest face
=============  ==============  ==========================================================================

:func:`resolve_label` maps a name onto a label the generator knows; names are matched case-insensitively.
"""

from __future__ import annotations

VRM_PRESETS: dict[str, str] = {"happy": "happy", "angry": "angry", "sad": "sad", "surprised": "surprise",
                               "relaxed": "high_smile", "neutral": "neutral"}


def resolve_label(name: str, labels: list[str]) -> str:
    """``name`` if the generator knows it, else its VRM preset's label if known, else ``name`` unchanged."""
    if name in labels:
        return name
    key = name.strip().lower()
    for label in labels:
        if label.lower() == key:
            return label
    target = VRM_PRESETS.get(key)
    return target if target in labels else name
