"""Free-form edit prompts -> a Factor, so that a prompt typed in the dashboard works offline.

``interpret_prompt("dim the lights and add a green mug")`` returns the Factor (its edit program
read from the words by ``core/programs/parser.py``; the typed text becomes every camera's prompt
and the critic's instruction) and one line saying what was understood, e.g.
``understood as: relight(intensity 0.5) + add_object(mug, green)``. A prompt it cannot read raises
:class:`PromptError` with a one-line reason naming the words it could not place.

A program that a paper category expresses (one coloured light, one mat colour, one object, one
person, a mat colour + zoom in) becomes a factor of that category and params, exactly as typed
factors of earlier releases (``yellow light`` -> lighting, ``target_color = "yellow"``); any other
program is a factor of category ``program`` with ``params.ops``.
"""
from __future__ import annotations

import re
from typing import Any, Sequence

from ..factors import Factor, make_factor
from ..programs.base import Program
from ..programs.parser import PromptError, parse_program

__all__ = ["PromptError", "interpret_prompt", "parse_prompt", "legacy_params", "program_factor"]


def _slug(*parts: object) -> str:
    return re.sub(r"[^a-z0-9]+", "_", "_".join(str(p) for p in parts if p).lower()).strip("_") or "typed"


# a typed factor's default name: per op a short word and its arguments ("zoom_out_0_87", "mug_grey_person_left")
_OP_WORD = {"relight": "light", "resurface": "mat", "geometry": "", "add_object": "", "add_person": "person"}
NAME_CHARS = 24  # short enough for the dashboard's tables


def short_name(program: Program) -> str:
    """A short readable default name for a typed program: at most NAME_CHARS, cut at a word."""
    parts = []
    for op in program.ops:
        text = op.describe()
        args = text[text.find("(") + 1:text.rfind(")")] if "(" in text else ""
        parts.append(_slug(_OP_WORD.get(op.name, op.name), args) if args else _slug(op.name))
    name = "_".join(p for p in parts if p)
    if len(name) > NAME_CHARS:
        name = name[:NAME_CHARS + 1].rsplit("_", 1)[0] if "_" in name[:NAME_CHARS + 1] else name[:NAME_CHARS]
    return name.strip("_") or "typed"


def legacy_params(program: Program) -> tuple[str, dict[str, Any], str] | None:
    """(category, params, default name) when a paper category expresses the program, else None."""
    ops = program.ops
    if any(op.cameras for op in ops):
        return None
    names = [op.name for op in ops]
    if names == ["relight"] and ops[0].legacy:
        return "lighting", {"target_color": ops[0].color}, _slug("light", ops[0].color)
    if names == ["resurface"] and ops[0].legacy:
        return "background", {"target_color": ops[0].color}, _slug("mat", ops[0].color)
    if names == ["add_object"]:
        op = ops[0]
        if op.count == 1 and op.placement in ("auto", "mat_edge" if op.resolved_size() == "large" else "on_mat") \
                and op.shape == "sprite" and op.target_object:
            params = {"target_object": op.target_object, "size": op.resolved_size()}
            if op.color is not None:
                params["target_color"] = op.color
            return "distractor", params, _slug(op.target_object, op.color)
    if names == ["add_person"] and ops[0].count == 1 and ops[0].placement in ("auto", "behind"):
        return "person", ({"target_color": ops[0].color} if ops[0].color is not None else {}), "person"
    if names == ["resurface", "geometry"] and ops[0].legacy and ops[1].legacy:
        return "geometry", {"target_color": ops[0].color, "zoom": ops[1].zoom}, "table_height"
    return None


def program_factor(program: Program, text: str, cameras: Sequence[str], name: str | None = None) -> Factor:
    """The factor a typed (or edited) program makes: its paper category if one expresses it."""
    clean = " ".join(text.split()).replace("<", "(").replace(">", ")")  # no template variables
    legacy = legacy_params(program)
    if legacy is not None:
        category, params, default = legacy
        raw = {"name": name or default, "category": category, "params": params}
    else:
        default = short_name(program)
        raw = {"name": name or default, "ops": program.to_json()}
    raw.update(prompts={cam: clean for cam in cameras}, instruction=clean[:200])
    return make_factor(raw, list(cameras))


def interpret_prompt(text: str, cameras: Sequence[str] = ("overhead", "wrist"),
                     name: str | None = None, translator: Any = None) -> tuple[Factor, str]:
    """Typed prompt -> (Factor, "understood as: <program>") or PromptError. ``translator`` (e.g.
    ``core.programs.translate.LLMTranslator``) replaces the offline parser: its program is
    validated like typed input."""
    if translator is not None:
        program, notes = translator.translate(text), [f"translated by {translator.name}"]
    else:
        program, notes = parse_program(text)
    factor = program_factor(program, text, cameras, name)
    line = f"understood as: {program.describe()}"
    return factor, line + ("" if not notes else " (" + "; ".join(notes) + ")")


def parse_prompt(text: str, cameras: Sequence[str] = ("overhead", "wrist")) -> Factor:
    """Typed prompt -> Factor, or PromptError with a one-line explanation."""
    return interpret_prompt(text, cameras)[0]
