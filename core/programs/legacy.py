"""How a factor written as ``category`` + ``params`` reads as an edit program (done once, at load).

A factor is its program (``Factor.program``); the paper's categories are a way of writing one, read
here when the library loads and nowhere else. Each maps to the program that reproduces the edits of
earlier releases pixel for pixel:

| category | program |
|---|---|
| lighting | ``relight(color)`` (appendix A's "extremely intense" light, region auto) |
| background | ``resurface(mat, color)`` |
| distractor | ``add_object(target_object, color, size)`` |
| person | ``add_person(color)`` |
| geometry | ``resurface(mat, color) + geometry(zoom)`` (appendix A: recolour the mat, then zoom on the table) |

``params.ops`` (a factor written as ops, whatever its category) is that program itself.
"""
from __future__ import annotations

from typing import Any, Mapping

from ..factors import FactorError
from .base import Program, ProgramError
from .camera import Camera
from .geometry import Geometry
from .objects import AddObject, AddPerson
from .relight import Relight
from .resurface import Resurface


def written_program(name: str, category: str, params: Mapping[str, Any]) -> Program:
    """The program of a factor written as ``category`` + ``params`` (FactorError naming the factor
    and field when it is malformed)."""
    p = params
    try:
        if "ops" in p:
            return Program.from_json(p["ops"])
        if category == "lighting":
            return Program((Relight(color=p.get("target_color", "red")),))
        if category == "background":
            return Program((Resurface(surface="mat", color=p.get("target_color", "blue")),))
        if category == "distractor":
            size = p.get("size") or "auto"
            return Program((AddObject(target_object=p.get("target_object") or "box", color=p.get("target_color"),
                                      size=str(size).lower() if isinstance(size, str) else size),))
        if category == "person":
            return Program((AddPerson(color=p.get("target_color")),))
        if category == "geometry":
            zoom = _zoom(p.get("zoom", 1.15), name)
            return Program((Resurface(surface="mat", color=p.get("target_color", "pale grey")), Geometry(zoom=zoom)))
    except ProgramError as exc:
        raise FactorError(f"factor {name!r}: params: {exc}") from None
    raise FactorError(f"factor {name!r}: category {category!r} has no edit program; give it "
                      f"params.ops = [...]")


def _zoom(v: Any, name: str) -> float:
    try:
        zoom = float(v)
    except (TypeError, ValueError):
        raise FactorError(f"factor {name!r}: params.zoom must be a number, got {v!r}") from None
    if not 1.0 <= zoom <= 3.0:
        raise FactorError(f"factor {name!r}: params.zoom must be in [1, 3], got {zoom} "
                          f"(a lower, farther table is an op: geometry(zoom < 1))")
    return zoom


__all__ = ["written_program", "Relight", "Resurface", "AddObject", "AddPerson", "Geometry", "Camera"]
