"""Length units: the one table of millimetres per unit, used by the runtime, the writers and the readers."""

from __future__ import annotations

from .errors import InputError

UNITS = {"mm": 1.0, "cm": 10.0, "m": 1000.0}  # millimetres per unit


def unit_scale(units: str) -> float:
    """Millimetres per ``units`` ('mm', 'cm' or 'm'); :class:`InputError` for anything else."""
    try:
        return UNITS[units]
    except KeyError:
        raise InputError(f"unknown units '{units}'; use one of {', '.join(UNITS)}") from None
