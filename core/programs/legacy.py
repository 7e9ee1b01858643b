"""A factor's program: its ``ops`` if it has them, else the one-op program its category reads as.

The paper's categories map to programs that reproduce the edits of earlier releases pixel for pixel:

| category | program |
|---|---|
| lighting | ``relight(color)`` (appendix A's "extremely intense" light, region auto) |
| background | ``resurface(mat, color)`` |
| distractor | ``add_object(target_object, color, size)`` |
| person | ``add_person(color)`` |
| geometry | ``resurface(mat, color) + geometry(zoom)`` (appendix A: recolour the mat, then zoom on the table) |
"""
from __future__ import annotations

from typing import Any

from ..factors import Factor, FactorError
from .base import Program, ProgramError
from .camera import Camera
from .geometry import Geometry
from .objects import AddObject, AddPerson
from .relight import Relight
from .resurface import Resurface


def program_for(factor: Factor) -> Program:
    """The factor's edit program (FactorError naming the factor and field when it is malformed)."""
    p = factor.params
    try:
        if "ops" in p:
            return Program.from_json(p["ops"])
        cat = factor.category
        if cat == "lighting":
            return Program((Relight(color=p.get("target_color", "red")),))
        if cat == "background":
            return Program((Resurface(surface="mat", color=p.get("target_color", "blue")),))
        if cat == "distractor":
            size = p.get("size") or "auto"
            return Program((AddObject(target_object=p.get("target_object") or "box", color=p.get("target_color"),
                                      size=str(size).lower() if isinstance(size, str) else size),))
        if cat == "person":
            return Program((AddPerson(color=p.get("target_color")),))
        if cat == "geometry":
            zoom = _zoom(p.get("zoom", 1.15), factor)
            return Program((Resurface(surface="mat", color=p.get("target_color", "pale grey")), Geometry(zoom=zoom)))
    except ProgramError as exc:
        raise FactorError(f"factor {factor.name!r}: params: {exc}") from None
    raise FactorError(f"factor {factor.name!r}: category {factor.category!r} has no edit program; give it "
                      f"params.ops = [...]")


def _zoom(v: Any, factor: Factor) -> float:
    try:
        zoom = float(v)
    except (TypeError, ValueError):
        raise FactorError(f"factor {factor.name!r}: params.zoom must be a number, got {v!r}") from None
    if not 1.0 <= zoom <= 3.0:
        raise FactorError(f"factor {factor.name!r}: params.zoom must be in [1, 3], got {zoom} "
                          f"(a lower, farther table is an op: geometry(zoom < 1))")
    return zoom


__all__ = ["program_for", "Relight", "Resurface", "AddObject", "AddPerson", "Geometry", "Camera"]
