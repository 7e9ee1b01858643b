"""Typed prompt -> edit program, offline, or a one-line refusal naming the words it could not place.

``parse_program("dim the lights and add two green mugs on the left")`` ->
``relight(intensity 0.5) + add_object(mug, green, count 2, right)`` and the notice
``left: the robot's left, the overhead image's right``.

The words are read by the grammar of ``core/programs/grammar.py`` (vocabulary, then Lark phrases);
this module turns each clause's phrases into ops and the clauses into a program. Each phrase either
heads an op, modifies one, or is refused by name: nothing a prompt says is dropped.

::

    parser_clause    a clause being read (its phrases, which are used) and the modifiers: colours,
                     counts, sizes, placements, directions, quantities, amounts
    parser_heads     light -> relight, surface -> resurface, object / person -> add_object /
                     add_person, camera effect -> camera
    parser_geometry  raise, lower, closer, farther, move, shift, zoom, rotate, height -> geometry
    parser           a clause -> its ops (what is left over refused); the clauses -> the program

A clause with only modifiers ("..., on the left") refines the clause before it; one a head cannot
complete alone may be completed by the next ("colorize the bottom half with an intense red hue").
"""
from __future__ import annotations

import re

from .base import Op, Program, ProgramError
from .camera import Camera
from .grammar import GrammarError, Phrase, parse
from .parser_clause import Clause, PromptError, cameras_of, known_objects, surfaces_of
from .parser_geometry import GEO_KINDS, read_geometry
from .parser_heads import read_camera_effect, read_light, read_object, read_surface
from .resurface import Resurface


# -- a clause -> ops --------------------------------------------------------------------------------
def _read_clause(c: Clause) -> list[Op]:
    for i in c.of("NOT"):
        raise c.refuse([c.phrases[i].text], "an edit adds or changes things; removing one is not an op")
    unknown = [c.phrases[i].text for i in c.of("UNKNOWN")]
    ops: list[tuple[int, Op]] = []
    cams = cameras_of(c)
    effects = c.of("effect_np")
    if effects:
        ops.append((effects[0], read_camera_effect(c, effects)))
    for i in c.of("person_np"):
        ops.append((i, read_object(c, i, person=True)))
    for i in c.of("object_np"):
        ops.append((i, read_object(c, i, person=False)))
    geo = [i for k in GEO_KINDS for i in c.of(k)]
    if c.of("light_np") and not c.of("surface_np", "camera_np"):
        # "lower the lights" / "raise the lighting": the light's intensity, not the table
        for i in c.of("RAISE", "LOWER"):
            bright = c.phrases[i].kind == "RAISE"
            c.phrases[i] = Phrase("BRIGHT" if bright else "DIM", c.phrases[i].words, {"value": 1.4 if bright else 0.5})
        geo = [i for k in GEO_KINDS for i in c.of(k)]
    surf_ops = []
    for i in surfaces_of(c):
        op = read_surface(c, i)
        if op is not None:
            surf_ops.append((i, op))
    lights = c.of("light_np")
    light_words = c.of("DIM", "BRIGHT", "TEMP") if not geo else []
    if lights or light_words or (c.of("INTENSE") and not ops):
        ops.append(((lights or light_words or c.of("INTENSE"))[0], read_light(c, lights)))
    ops += surf_ops
    if geo:
        ops.append((min(geo), read_geometry(c)))
    if not ops:
        return []
    # free colours / amounts left over: a colour next to a person or object head already read is refused
    for i, p in enumerate(c.phrases):
        if i in c.used:
            continue
        if p.kind in ("FUNC", "IN", "lone") or (p.kind == "COUNT" and p.fields.get("value") == 1):
            c.use(i)
        elif p.kind in ("PLACE", "TARGET") and p.fields["value"] in ("to", "into", "by", "at", "of", "from", "on",
                                                                        "under", "over", "above", "around"):
            c.use(i)
        elif p.kind == "surface_np" and not p.fields.get("PATTERN") and p.fields.get("colours", []) in ([], ["pink"]) \
                and (p.fields.get("colours") != ["pink"] or p.fields["SURFACE"][0] == "mat"):
            c.use(i)  # "on the table", "at the edge of the pink mat": the surface as a reference
        elif p.kind == "camera_np" and (not p.fields.get("CAMNAME") or cams):
            c.use(i)
    left = [p.text for i, p in enumerate(c.phrases) if i not in c.used]
    if unknown:
        raise c.refuse(unknown, _hint())
    if left:
        raise c.refuse(left, f"does not fit the change read from {c.text!r} "
                       f"({' + '.join(op.describe() for _, op in sorted(ops, key=lambda t: t[0]))})")
    out = []
    for _, op in sorted(ops, key=lambda t: t[0]):
        if cams and not op.cameras:
            op = type(op).from_json({**op.to_json(), "cameras": list(cams)})
        out.append(op)
    return out


def _hint() -> str:
    return (f"name a light (colour, 'dim', 'warm'), a surface colour or pattern ('purple mat', 'checkered "
            f"table'), an object to add ({known_objects()}), a person, a table height or camera move ('lower the "
            f"table by 5 cm'), or a camera effect ('blur', 'fog', 'noise')")


def _merge_camera(ops: list[Op]) -> list[Op]:
    """"blur and noise": one camera op with both effects (when their fields and cameras do not clash)."""
    out: list[Op] = []
    for op in ops:
        prev = out[-1] if out else None
        if isinstance(op, Camera) and isinstance(prev, Camera) and op.cameras == prev.cameras:
            a, b = prev.to_json(), op.to_json()
            if not (set(a) & set(b)) - {"op", "cameras"}:
                out[-1] = Camera.from_json({**a, **b})
                continue
        out.append(op)
    return out


def parse_program(text: str) -> tuple[Program, list[str]]:
    """Prompt -> (Program, notices), or PromptError naming the words it could not place."""
    if not isinstance(text, str) or not text.strip():
        raise PromptError("empty prompt: describe a change, e.g. 'dim the lights and add a red mug'")
    clean = " ".join(text.split())
    notes: list[str] = []
    templates = re.findall(r"<[^<>]*>", clean)
    if templates:
        notes.append(f"ignored template variable(s) {', '.join(templates)}")
        clean_words = re.sub(r"<[^<>]*>", " ", clean)
    else:
        clean_words = clean
    try:
        clauses = parse(clean_words)
    except GrammarError as exc:
        raise PromptError(f"cannot read {clean!r}: {exc}") from None
    ops: list[Op] = []
    previous: list[Phrase] | None = None
    prev_ops = 0
    k = 0
    while k < len(clauses):
        phrases = clauses[k]
        k += 1
        text_ = " ".join(p.text for p in phrases)
        c = Clause(text_, clean, list(phrases))
        try:
            got = _read_clause(c)
        except ProgramError as exc:
            raise PromptError(f"cannot place {text_!r} in {clean!r}: {exc}") from None
        except PromptError:
            if k >= len(clauses):
                raise
            # "colorize the bottom half with an intense red hue": the next clause completes this one
            c = Clause(text_ + " " + " ".join(p.text for p in clauses[k]), clean, list(phrases) + list(clauses[k]))
            try:
                got = _read_clause(c)
            except (PromptError, ProgramError):
                got = None
            if not got:
                _read_clause(Clause(text_, clean, list(phrases)))  # raises the first clause's own refusal
            phrases = list(phrases) + list(clauses[k])
            text_ = c.text
            k += 1
        if not got and previous is not None:
            # a refinement of the clause before ("a red light, from the left")
            merged = Clause(" ".join(p.text for p in previous + phrases), clean, list(previous) + list(phrases))
            try:
                again = _read_clause(merged)
            except ProgramError as exc:
                raise PromptError(f"cannot place {merged.text!r} in {clean!r}: {exc}") from None
            del ops[len(ops) - prev_ops:]
            ops.extend(again)
            notes.extend(n for n in merged.notes if n not in notes)
            previous, prev_ops = previous + list(phrases), len(again)
            continue
        if not got:
            words = [p.text for p in phrases if p.kind not in ("FUNC",)]
            if any(p.kind == "surface_np" for p in phrases):
                s = next(p for p in phrases if p.kind == "surface_np").fields["SURFACE"][0]
                raise PromptError(f"cannot place {text_!r} in {clean!r}: a {s} change needs a colour ('purple {s}') "
                                  f"or a pattern ('checkered {s}')" + (" (the mat is pink already)" if
                                                                      "pink" in text_ else ""))
            raise PromptError(f"cannot place {', '.join(repr(w) for w in words) or repr(text_)} in {clean!r}: {_hint()}")
        ops.extend(got)
        notes.extend(n for n in c.notes if n not in notes)
        previous, prev_ops = list(phrases), len(got)
    ops = _merge_camera(ops)
    # recolour first, then move: the paper's table height order (the colour follows the zoom)
    ops = [op for op in ops if not op.geometric] + [op for op in ops if op.geometric] \
        if any(isinstance(o, Resurface) for o in ops) and any(o.geometric for o in ops) else ops
    return Program(tuple(ops)), notes


__all__ = ["parse_program", "PromptError"]
