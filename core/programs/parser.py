"""Typed prompt -> edit program, offline, or a one-line reason naming the words it could not place.

``parse_program("dim the lights and add two green mugs on the left")`` ->
``relight(intensity 0.5) + add_object(mug, green, count 2, left)``.

The prompt is split into clauses at commas, semicolons, "+", "and", "with", "plus", "then" (a
colour pair such as "black and white" stays together; a clause that names no change, e.g. "with
red shirts", refines the clause before it). Each clause becomes one op, by the first rule that
matches:

1. a surface (mat, tablecloth, background, platform -> mat; table, tabletop -> table; floor, ground,
   carpet -> floor) with a pattern word (checker, stripes, speckled, ...) -> ``resurface``;
2. a camera word (blur, out of focus, noise, grain, over/under-exposed, fog, haze, mist, smoke,
   smudge, dirty lens) -> ``camera``;
3. a person word (person, people, man, woman, worker, ...) -> ``add_person``;
4. a known object (the sprite set's words) or a generated shape (disc, circle, square, triangle)
   -> ``add_object``; an unknown thing to add is an error naming it;
5. a geometry word (height, zoom, raise, lower, closer, farther, shift, move, rotate, tilt) ->
   ``geometry`` (zoom in for raise / higher / closer / zoom in, out for lower / farther / zoom out; a
   number like ``1.3x``, ``0.8x`` or ``20%``); with a colour, the mat is recoloured first (the paper's
   table height);
6. a light word (light, lamp, lighting, illumination, hue, tint, glow) or an intensity / temperature
   word (dim, dark, darker, bright, brighter, harsh, warm, cool, 3000k) -> ``relight``;
7. a surface with a colour -> ``resurface``.

Counts: a / one / two / a pair of / a couple of / three ... / several (3) / many (5) / digits.
Placement: left, right, behind (back, far side), in front, on the mat, at the edge. Size: large /
small words. "overhead camera" / "wrist camera" limit the clause's op to that camera.
"""
from __future__ import annotations

import re
from typing import Sequence

from ..editors.colors import COLORS, MODIFIERS
from ..editors.sprites import manifest
from ..factors import FactorError
from .base import Op, Program, ProgramError
from .camera import Camera
from .geometry import Geometry
from .objects import AddObject, AddPerson
from .relight import Relight
from .resurface import Resurface


class PromptError(FactorError):
    """A typed prompt the offline parser cannot place (the message names the word and what it knows)."""


PERSON_WORDS = ("person", "persons", "human", "humans", "man", "men", "woman", "women", "people", "someone",
                "worker", "workers", "child", "children", "operator", "bystander")
SURFACES = {"mat": "mat", "tablecloth": "mat", "background": "mat", "platform": "mat", "surface": "mat",
            "table": "table", "tabletop": "table", "desk": "table", "floor": "floor", "ground": "floor",
            "carpet": "floor", "rug": "floor"}
PATTERNS = {"checker": "checker", "checkered": "checker", "checkerboard": "checker", "chequered": "checker",
            "checked": "checker", "checkers": "checker", "plaid": "checker", "tiled": "checker", "tiles": "checker",
            "stripes": "stripes", "striped": "stripes", "stripy": "stripes", "stripe": "stripes",
            "speckled": "noise", "mottled": "noise", "marble": "noise", "marbled": "noise", "granite": "noise",
            "camouflage": "noise", "spotted": "noise", "patterned": "checker", "pattern": None, "texture": None,
            "textured": "noise"}
SHAPE_WORDS = {"disc": "disc", "disk": "disc", "circle": "disc", "square": "square", "rectangle": "square",
               "triangle": "triangle"}
GEOMETRY_IN = ("raise", "raised", "higher", "taller", "closer", "nearer", "elevate", "elevated", "up")
GEOMETRY_OUT = ("lower", "lowered", "farther", "further", "away", "distant", "smaller", "down")
GEOMETRY_WORDS = ("height", "zoom", "zoomed", "shift", "shifted", "move", "moved", "rotate", "rotated", "tilt",
                  "tilted", "turned", "offset") + GEOMETRY_IN[:-1] + GEOMETRY_OUT[:-1]
LIGHT_WORDS = ("lighting", "light", "lights", "lamp", "lamps", "illumination", "illuminate", "illuminated", "lit",
               "hue", "tint", "glow", "colorize", "colourise", "colorise", "colourize", "tone", "sunlight",
               "spotlight", "lightbulb", "bulb")
DIM = {"dim": 0.5, "dimmer": 0.5, "dimmed": 0.5, "darker": 0.5, "darken": 0.5, "darkened": 0.5, "gloomy": 0.45,
       "dusk": 0.45, "low": 0.55, "dark": 0.35, "night": 0.3, "pitch": 0.2, "blackout": 0.15}
BRIGHT = {"bright": 1.4, "brighter": 1.4, "brighten": 1.4, "brightened": 1.4, "harsh": 1.8, "glare": 1.8,
          "blinding": 2.2, "intense": None, "strong": 1.6, "stronger": 1.6}
TEMPERATURE = {"warm": 3000.0, "warmer": 3000.0, "tungsten": 2700.0, "incandescent": 2700.0, "candlelight": 1900.0,
               "sunset": 2500.0, "cool": 8000.0, "cooler": 8000.0, "cold": 9000.0, "daylight": 6500.0,
               "fluorescent": 5000.0, "overcast": 7500.0}
CAMERA_WORDS = {"blur": "blur", "blurry": "blur", "blurred": "blur", "defocus": "blur", "defocused": "blur",
                "unfocused": "blur", "focus": "blur", "soft": None, "noise": "noise", "noisy": "noise",
                "grain": "noise", "grainy": "noise", "static": "noise", "overexposed": "over",
                "overexposure": "over", "underexposed": "under", "underexposure": "under", "exposure": "over",
                "fog": "haze", "foggy": "haze", "haze": "haze", "hazy": "haze", "mist": "haze", "misty": "haze",
                "smoke": "haze", "smoky": "haze", "steam": "haze", "smudge": "occlusion", "smudged": "occlusion",
                "smear": "occlusion", "smeared": "occlusion", "dirty": "occlusion", "dirt": "occlusion",
                "occluded": "occlusion", "occlusion": "occlusion", "obstructed": "occlusion", "covered": None,
                "lens": None}
COUNTS = {"a": 1, "an": 1, "one": 1, "single": 1, "two": 2, "pair": 2, "couple": 2, "both": 2, "three": 3,
          "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8, "several": 3, "few": 3, "many": 5, "lots": 5,
          "multiple": 3, "some": 2}
LARGE = ("large", "big", "huge", "tall", "giant", "enormous", "oversized")
SMALL = ("small", "tiny", "little", "mini", "miniature")
STRONG = ("very", "heavily", "heavy", "thick", "dense", "extremely", "strongly", "really", "completely")
WEAK = ("slightly", "slight", "light", "mild", "mildly", "faint", "little", "bit", "subtle")
STOP = set("""a an the of to in on at by with and or for from into onto it its is are be make made making
    add added adding put place placed insert inserted show shows showing have has there some more less much
    change changed changes turn turned turns become becomes set scene image picture photo view please
    all this that these those as so very bit slightly near next beside around over under side edge left
    right behind front back top bottom half whole entire everything every new different kind sort like
    sitting standing lying placed stands sits appear appears visible instead than color colour colored
    coloured shade""".split())


def _tokens(text: str) -> list[str]:
    found = re.findall(r"#[0-9a-f]{6}|\d+(?:\.\d+)?(?:\s?(?:%|x\b|k\b|deg\b|degrees\b))?|[a-z]+", text.lower())
    return [t.replace(" ", "") for t in found]


def _colors(words: list[str]) -> list[str]:
    """Colour phrases in order ("light blue", "#ffcc00"), ignoring the pink of "the pink mat"."""
    out = []
    for i, w in enumerate(words):
        if w.startswith("#"):
            out.append((i, w))
        elif w in COLORS:
            mods, j = [], i - 1
            while j >= 0 and words[j] in MODIFIERS and not (words[j] == "light" and j > 0 and words[j - 1] in COLORS):
                mods.insert(0, words[j])
                j -= 1
            out.append((j, " ".join(mods + ["grey" if w == "gray" else w])))
    out = [c for c in out if not (c[1] == "pink" and c[0] + 2 < len(words) + 1 and "mat" in words[c[0] + 1: c[0] + 3])]
    # "to <colour>" wins over the colour of what is being changed ("turn the red mat into dark blue")
    for k, (i, phrase) in enumerate(out):
        start = i + 1 if i >= 0 else 0
        before = words[start - 1] if start > 0 else ""
        if before in ("to", "into", "becomes", "turns"):
            return [phrase] + [p for j, (_, p) in enumerate(out) if j != k]
    return [p for _, p in out]


def _modifier_words(words: list[str]) -> set[int]:
    """Indices of "light" / "dark" used as colour modifiers ("light blue"), not as light or intensity."""
    return {i for i, w in enumerate(words) if w in MODIFIERS and i + 1 < len(words) and words[i + 1] in COLORS}


def _number(words: list[str], kind: str) -> float | None:
    for w in words:
        m = re.fullmatch(r"(\d+(?:\.\d+)?)(%|x|k|deg|degrees)?", w)
        if not m:
            continue
        v, unit = float(m.group(1)), m.group(2) or ""
        if kind == "zoom" and unit in ("x", "") and 0.5 <= v <= 3.0 and v != 1.0:
            return v
        if kind == "zoom" and unit == "%":
            return v
        if kind == "factor" and unit == "%" and 0 < v <= 400:
            return v / 100.0
        if kind == "factor" and unit == "x" and 0.05 <= v <= 4:
            return v
        if kind == "kelvin" and (unit == "k" or v >= 1500) and 1500 <= v <= 15000:
            return v
        if kind == "deg" and unit in ("deg", "degrees") and v <= 30:
            return v
    return None


def _count(words: list[str]) -> int:
    for i, w in enumerate(words):
        if re.fullmatch(r"[1-8]", w):
            return int(w)
        if w in COUNTS and w not in ("a", "an"):
            return COUNTS[w]
    return 1


def _placement(text: str, person: bool) -> str:
    if re.search(r"\b(left)\b", text):
        return "left"
    if re.search(r"\b(right)\b", text):
        return "right"
    if re.search(r"\b(behind|back|far side|far edge|background)\b", text):
        return "behind"
    if re.search(r"\b(in front|front|near side|foreground)\b", text):
        return "front"
    if not person and re.search(r"\b(on|onto|on top of) (the |a )?(pink |)(mat|table|tablecloth|surface|platform)\b", text):
        return "on_mat"
    if not person and re.search(r"\b(edge|beside|next to|border)\b", text):
        return "mat_edge"
    return "auto"


def _cameras(text: str) -> tuple[str, ...]:
    cams = tuple(c for c in ("overhead", "wrist") if re.search(rf"\b{c}\b", text))
    return cams


def _strength(words: list[str]) -> float:
    if any(w in STRONG for w in words):
        return 1.6
    if any(w in WEAK for w in words):
        return 0.55
    return 1.0


def _find_object(text: str) -> str | None:
    best = None
    for name, entry in manifest().items():
        if name == "person":
            continue
        for word in entry["words"]:
            if re.search(rf"\b{re.escape(word)}s?\b", text) and (best is None or len(word) > len(best)):
                best = word
    return best


def _size(words: list[str]) -> str:
    return "large" if any(w in LARGE for w in words) else "small" if any(w in SMALL for w in words) else "auto"


# -- one clause -> one op ---------------------------------------------------------------------------
def parse_clause(clause: str) -> "Op | list[Op] | None":
    """One clause -> one op (two for a coloured table height), or None when it names no change."""
    text = clause.strip().lower()
    words = _tokens(text)
    if not words:
        return None
    mods = _modifier_words(words)
    plain = [w for i, w in enumerate(words) if i not in mods]
    colors = _colors(words)
    cams = _cameras(text)
    kw = {"cameras": cams} if cams else {}
    surface = next((SURFACES[w] for w in plain if w in SURFACES), None)
    pattern_words = [w for w in plain if w in PATTERNS]
    if surface is not None and pattern_words:
        pattern = next((PATTERNS[w] for w in pattern_words if PATTERNS[w]), "checker")
        cols = colors[:2] if len(colors) >= 2 else ([colors[0], "white"] if colors else ["black", "white"])
        scale = 0.08 if any(w in ("fine", "small", "tiny", "thin", "narrow") for w in plain) else \
            0.3 if any(w in ("large", "big", "wide", "coarse", "broad") for w in plain) else 0.17
        return Resurface(surface=surface, pattern=pattern, colors=tuple(cols), scale=scale, **kw)
    camera_kinds = {CAMERA_WORDS[w] for w in plain if CAMERA_WORDS.get(w)}
    if "focus" in plain and not re.search(r"out of focus|unfocus|defocus", text):
        camera_kinds.discard("blur")
    if camera_kinds:
        s = _strength(plain)
        frac = _number(words, "factor")
        fields = {}
        if "blur" in camera_kinds:
            fields["blur"] = round(1.5 * s, 2)
        if "noise" in camera_kinds:
            fields["noise"] = round(12.0 * s, 1)
        if "over" in camera_kinds:
            fields["exposure"] = round(min(3.5, 1 + 0.6 * s), 2)
        if "under" in camera_kinds:
            fields["exposure"] = round(max(0.25, 1 - 0.45 * s), 2)
        if "haze" in camera_kinds:
            fields["haze"] = round(min(0.85, 0.45 * s), 2)
        if "occlusion" in camera_kinds:
            fields["occlusion"] = round(min(0.5, frac if frac and frac < 0.6 else 0.15 * s), 3)
        return Camera(**fields, **kw)
    if any(w in PERSON_WORDS for w in plain):
        return AddPerson(color=colors[0] if colors else None, count=_count(plain), placement=_placement(text, True), **kw)
    obj = _find_object(text)
    shape = next((SHAPE_WORDS[w] for w in plain if w in SHAPE_WORDS), None)
    if obj is not None or shape is not None:
        return AddObject(target_object=obj, color=colors[0] if colors else None, size=_size(plain),
                         count=_count(plain), placement=_placement(text, False), shape=shape or "sprite", **kw)
    has_geometry = any(w in GEOMETRY_WORDS for w in plain) or "zoom" in text
    lightish = any(w in LIGHT_WORDS for w in plain)
    if has_geometry and not (lightish and not re.search(r"\b(zoom|height|table|camera|view)\b", text)):
        geo = _geometry(text, plain, words, kw)
        if colors and geo.zoom >= 1.0 and geo.shift == (0.0, 0.0) and not geo.rotate:
            return [Resurface(surface="mat", color=colors[0], **kw), geo]  # the paper's table height
        return geo
    dim = [DIM[w] for w in plain if w in DIM]
    bright = [BRIGHT[w] for w in plain if w in BRIGHT and BRIGHT[w]]
    temp = _number(words, "kelvin") or next((TEMPERATURE[w] for w in plain if w in TEMPERATURE), None)
    if lightish or dim or bright or temp:
        intensity = _number(words, "factor")
        if intensity is None and dim:
            intensity = min(dim) * (0.7 if any(w in STRONG for w in plain) else 1.0)
        elif intensity is None and bright:
            intensity = max(bright) * (1.2 if any(w in STRONG for w in plain) else 1.0)
        color = colors[0] if colors else None
        if color is None and intensity is None and temp is None:
            if surface is None:
                raise PromptError(f"cannot place {clause.strip()!r}: a light change needs a colour ('yellow light'), "
                                  f"an intensity ('dim', 'bright', '50%') or a temperature ('warm', '3000k')")
            return None
        region = "auto"
        if re.search(r"\bfrom the left\b|\bleft side\b|\bon the left\b", text):
            region = "left"
        elif re.search(r"\bfrom the right\b|\bright side\b|\bon the right\b", text):
            region = "right"
        elif re.search(r"\b(bottom|lower) half\b", text):
            region = "lower"
        elif re.search(r"\b(top|upper) half\b", text):
            region = "upper"
        elif re.search(r"\b(whole|entire|everywhere|all over)\b", text):
            region = "whole"
        return Relight(color=color, intensity=round(intensity, 3) if intensity else None, temperature=temp,
                       region=region, **kw)
    if surface is not None and re.search(r"\b(add|put|place|insert|sitting|standing|lying|resting)\b", text):
        _explain(clause, clause)  # something to add that is not an object we know, on a surface
    if surface is not None:
        if not colors:
            unknown = [w for w in plain if w not in STOP and w not in SURFACES and w not in PATTERNS
                       and w not in ("recolour", "recolor", "repaint", "paint", "pink")]
            if unknown:
                _explain(clause, clause)
            raise PromptError(f"cannot place {clause.strip()!r}: a {surface} change needs a colour ('purple {surface}') "
                              f"or a pattern ('checkered {surface}')")
        return Resurface(surface=surface, color=colors[0], **kw)
    return None


def _geometry(text: str, plain: list[str], words: list[str], kw: dict) -> Op:
    zoom = 1.0
    out = any(w in GEOMETRY_OUT[:-1] for w in plain) or "zoom out" in text or "zoomed out" in text
    inward = any(w in GEOMETRY_IN[:-1] for w in plain) or "zoom in" in text or "zoomed in" in text
    number = _number(words, "zoom")
    if number is not None and "%" in " ".join(words):
        number = 1.0 - number / 100.0 if out else 1.0 + number / 100.0
    if "height" in plain or "zoom" in text or out or inward:
        if number is not None:
            zoom = number
        else:
            zoom = 0.87 if out and not inward else 1.15
    shift = (0.0, 0.0)
    moved = any(w in ("shift", "shifted", "move", "moved", "offset") for w in plain)
    if moved:
        sign = -1.0 if "camera" in plain else 1.0  # a camera moved left sees the scene move right
        d = 0.08 * _strength(plain)
        if "left" in plain:
            shift = (-sign * d, 0.0)
        elif "right" in plain:
            shift = (sign * d, 0.0)
        elif "up" in plain:
            shift = (0.0, -sign * d)
        elif "down" in plain:
            shift = (0.0, sign * d)
        elif zoom == 1.0:
            shift = (0.08, 0.0)
    rotate = 0.0
    if any(w in ("rotate", "rotated", "tilt", "tilted", "turned") for w in plain):
        rotate = _number(words, "deg") or 8.0
        if "clockwise" in plain and "counterclockwise" not in plain and "anticlockwise" not in plain:
            rotate = -rotate
    if zoom == 1.0 and shift == (0.0, 0.0) and rotate == 0.0:
        zoom = 1.15
    return Geometry(zoom=round(float(zoom), 3), shift=shift, rotate=rotate, **kw)


# -- the whole prompt -------------------------------------------------------------------------------
_SPLIT = re.compile(r"\s*(?:,|;|\+|\band then\b|\bthen\b|\bplus\b|\balso\b|\band\b|\bwith\b|\bwhile\b)\s*")


def _clauses(text: str) -> list[str]:
    names = "|".join(sorted(COLORS, key=len, reverse=True))
    protected = re.sub(rf"\b({names})\s+and\s+({names})\b", r"\1 & \2", text.lower())
    protected = re.sub(r"\bsalt and pepper\b", "salt-pepper noise", protected)
    protected = re.sub(r"\b(black)\s*&\s*(white)\b", r"\1 & \2", protected)
    parts = [p.replace(" & ", " and ") for p in _SPLIT.split(protected) if p and p.strip()]
    return parts


def parse_program(text: str) -> tuple[Program, list[str]]:
    """Prompt -> (Program, notes), or PromptError naming the words it could not place."""
    if not isinstance(text, str) or not text.strip():
        raise PromptError("empty prompt: describe a change, e.g. 'dim the lights and add a red mug'")
    clean = " ".join(text.split())
    clauses = _clauses(clean)
    ops: list[Op] = []
    pending = ""
    notes: list[str] = []
    last: list[Op] = []
    for clause in clauses:
        try:
            op = parse_clause(clause)
        except ProgramError as exc:
            raise PromptError(f"cannot place {clause!r}: {exc}") from None
        if op is None and ops:
            # a refinement of the clause before ("two people with red shirts")
            try:
                merged = parse_clause(pending + " " + clause)
            except (ProgramError, PromptError):
                merged = None
            merged_ops = merged if isinstance(merged, list) else [merged] if merged is not None else []
            if merged_ops and [type(o) for o in merged_ops] == [type(o) for o in last]:
                del ops[len(ops) - len(last):]
                ops.extend(merged_ops)
                last, pending = merged_ops, pending + " " + clause
                continue
        if op is None:
            _explain(clause, clean)
        last = op if isinstance(op, list) else [op]
        ops.extend(last)
        pending = clause
    if len(ops) == 2 and isinstance(ops[0], Geometry) and isinstance(ops[1], Resurface) and ops[1].surface == "mat":
        ops = [ops[1], ops[0]]  # recolour, then move: the paper's table height order (the colour follows the zoom)
    return Program(tuple(ops)), notes


def _explain(clause: str, whole: str) -> None:
    vocab = set(SURFACES) | set(PATTERNS) | set(LIGHT_WORDS) | set(PERSON_WORDS)
    words = [w for w in re.findall(r"[a-z]+", clause.lower())
             if w not in STOP and w not in COLORS and w not in vocab and len(w) > 1]
    add = re.search(r"\b(add|put|place|insert)\b", clause.lower()) or re.search(
        r"\b(sitting|standing|lying|resting)\b", clause.lower())
    known = ", ".join(n.replace("_", " ") for n in manifest() if n != "person")
    if add and words:
        raise PromptError(f"cannot place {', '.join(repr(w) for w in words)} in {whole!r}: no known object to add "
                          f"(known: {known}, a person, or a shape: disc, square, triangle)")
    if words:
        raise PromptError(f"cannot place {', '.join(repr(w) for w in words)} in {whole!r}: name a light (colour, 'dim', "
                          f"'warm'), a surface colour or pattern ('purple mat', 'checkered table'), an object to add "
                          f"({known}), a person, a table height or camera move ('lower the table'), or a camera "
                          f"effect ('blur', 'fog', 'noise')")
    raise PromptError(f"cannot interpret {whole!r}: name a light colour ('yellow light'), a mat colour ('purple mat'), "
                      f"an object to add, a person, a table height or a camera effect")


__all__ = ["parse_program", "parse_clause", "PromptError"]
