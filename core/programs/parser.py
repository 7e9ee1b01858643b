"""Typed prompt -> edit program, offline, or a one-line refusal naming the words it could not place.

``parse_program("dim the lights and add two green mugs on the left")`` ->
``relight(intensity 0.5) + add_object(mug, green, count 2, right)`` and the notice
``left: the robot's left, the overhead image's right``.

The words are read by the grammar of ``core/programs/grammar.py`` (vocabulary, then Lark phrases);
this module turns each clause's phrases into ops. Each phrase either heads an op, modifies one, or
is refused by name: nothing a prompt says is dropped.

Heads (one op each): a light phrase, or a light adjective alone ("dim", "warm", "brighter") ->
``relight``; a surface with a colour, a target colour ("to blue") or a pattern -> ``resurface``;
an object or a generated shape -> ``add_object`` (a thing no sprite draws: the nearest sprite, with
a notice, or a refusal); a person -> ``add_person``; a camera effect -> ``camera``; a geometry word
(raise, lower, closer, farther, move, shift, zoom, rotate, height) -> ``geometry``.

Modifiers attach to the head of their clause: colours (a light's, a surface's, a person's shirt),
counts, sizes, placements, directions, quantities with units and amounts ("a bit" = half the
change, "much" / "very" = twice it, on a log scale for factors: dim 0.5 -> a bit 0.71 -> much 0.25).
Units and sides go through ``core/programs/units.py`` (the cell's calibrations; left / right are the
robot's). A clause with only modifiers ("..., on the left") refines the clause before it.

Defaults (no number given): dim 0.5, bright 1.4; raise / closer: zoom 1.15 (the paper's table
height edit), lower / farther 0.87; a camera moved 5 cm; a rotation 8 degrees; blur sigma 1.5 px,
noise 12 levels, haze 0.45, a smudge over 15% of the lens.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..editors.colors import parse_color
from ..editors.sprites import manifest
from ..factors import FactorError
from .base import Op, Program, ProgramError
from .camera import Camera
from .geometry import Geometry
from .grammar import GrammarError, Phrase, parse
from .objects import AddObject, AddPerson
from .relight import Relight
from .resurface import Resurface
from .units import CM_PER_UNIT, TABLE_ZOOM, UnitError, camera_shift, percent_intensity, table_zoom, zoom_table_cm


class PromptError(FactorError):
    """A typed prompt the offline parser cannot place (the message names the word and what it knows)."""


DEFAULT_ZOOM_IN, DEFAULT_ZOOM_OUT = 1.15, 0.87
DEFAULT_MOVE_CM = 5.0
DEFAULT_ROTATE = 8.0
SIDE = {"left": "right", "right": "left"}  # the robot's side -> the overhead image's side (units.py)


def _known() -> str:
    return ", ".join(n.replace("_", " ") for n in manifest() if n != "person")


@dataclass
class _Clause:
    """One clause being read: its phrases, which are used, the ops made and the notices."""

    text: str
    prompt: str
    phrases: list[Phrase]
    used: set[int] = field(default_factory=set)
    notes: list[str] = field(default_factory=list)

    def of(self, *kinds: str) -> list[int]:
        return [i for i, p in enumerate(self.phrases) if p.kind in kinds]

    def use(self, *idx: int) -> None:
        self.used.update(idx)

    def refuse(self, words: list[str], why: str) -> PromptError:
        return PromptError(f"cannot place {', '.join(repr(w) for w in words)} in {self.prompt!r}: {why}")

    def near(self, i: int, kinds: tuple[str, ...], before: bool = True) -> int | None:
        """The index of the nearest phrase of ``kinds`` after (or before) phrase ``i`` in this clause,
        skipping function words."""
        rng = range(i - 1, -1, -1) if before else range(i + 1, len(self.phrases))
        for j in rng:
            k = self.phrases[j].kind
            if k in kinds:
                return j
            if k not in ("FUNC", "COUNT", "PLACE", "IN"):
                return None
        return None


# -- helpers ----------------------------------------------------------------------------------------
def _amount(c: _Clause) -> float:
    """The clause's free amount words ("a bit" 0.5, "much" 2), multiplied; marks them used."""
    a = 1.0
    for i in c.of("amount"):
        a *= c.phrases[i].fields["amount"]
        c.use(i)
    return a


def _quantities(c: _Clause) -> list[tuple[int, float, str]]:
    return [(i, *c.phrases[i].fields["value"]) for i in c.of("quantity")]


def _cams(c: _Clause) -> tuple[str, ...]:
    out = []
    for i in c.of("camera_np"):
        for name in c.phrases[i].fields.get("CAMNAME", []):
            if name not in out:
                out.append(name)
    return tuple(out)


def _colour_ok(name: str, c: _Clause, word: str) -> str:
    try:
        parse_color(name)
    except FactorError:
        raise c.refuse([word], f"unknown colour {name!r}") from None
    return name


def _placement(c: _Clause, person: bool) -> str:
    """An object's or a person's placement from the clause's place and direction words."""
    found: list[tuple[str, list[int]]] = []
    for i in c.of("PLACE", "DIR"):
        p = c.phrases[i]
        v = p.fields["value"]
        if p.kind == "DIR" and v in SIDE:
            found.append((SIDE[v], [i]))
            c.notes.append(f"{v}: the robot's {v}, the overhead image's {SIDE[v]}")
        elif p.kind == "DIR":
            continue
        elif v == "on":
            nxt = c.near(i, ("surface_np", "DIR"), before=False)
            if nxt is not None and c.phrases[nxt].kind == "surface_np":
                surface = c.phrases[nxt].fields["SURFACE"][0]
                if surface == "floor":
                    raise c.refuse([p.text, "floor"], "an object can be placed on the mat, at its edge, behind, in "
                                   "front, left or right of it, not on the floor")
                found.append(("auto" if person else "on_mat", [i]))
            else:
                c.use(i)  # "on the left": the side is the placement
        elif v in ("edge", "beside", "by", "side", "at"):
            if v == "side" and c.near(i, ("DIR",), before=True) is not None:
                c.use(i)  # "on the left side"
                continue
            if v in ("edge", "beside", "by"):
                found.append(("auto" if person else "mat_edge", [i]))
            else:
                c.use(i)
        elif v in ("behind", "front"):
            found.append((v, [i]))
        elif v in ("from", "under", "above", "over", "across"):
            c.use(i)
    places = []
    for place, idx in found:
        c.use(*idx)
        if place not in places:
            places.append(place)
    specific = [p for p in places if p not in ("auto",)]
    if len(specific) > 1:
        if set(specific) <= {"mat_edge", "left", "right", "behind", "front"}:
            specific = [p for p in specific if p != "mat_edge"]  # "at the left edge"
        if len(specific) > 1:
            raise c.refuse(specific, "one placement per object (mat edge, on the mat, behind, in front, left or right)")
    return specific[0] if specific else "auto"


def _surfaces(c: _Clause) -> list[int]:
    return c.of("surface_np")


# -- the heads --------------------------------------------------------------------------------------
def _camera_effect(c: _Clause, idx: list[int]) -> Op:
    kinds: list[str] = []
    s = 1.0
    for i in idx:
        p = c.phrases[i]
        kinds += p.fields["EFFECT"]
        s *= p.fields.get("amount", 1.0)
        c.use(i)
    s *= _amount(c)
    fields: dict[str, float] = {}
    for i, v, unit in _quantities(c):
        if unit == "%" and "occlusion" in kinds and 0 < v <= 60:
            fields["occlusion"] = round(v / 100.0, 3)
            c.use(i)
    if "blur" in kinds:
        fields["blur"] = round(min(6.0, 1.5 * s), 2)
    if "noise" in kinds:
        fields["noise"] = round(min(80.0, 12.0 * s), 1)
    if "over" in kinds:
        fields["exposure"] = round(min(3.5, 1 + 0.6 * s), 2)
    if "under" in kinds:
        fields["exposure"] = round(max(0.25, 1 - 0.45 * min(s, 1.6)), 2)
    if "haze" in kinds:
        fields["haze"] = round(min(0.85, 0.45 * s), 2)
    if "occlusion" in kinds and "occlusion" not in fields:
        fields["occlusion"] = round(min(0.5, 0.15 * s), 3)
    for i in c.of("camera_np"):
        c.use(i)
    for i in c.of("PLACE"):
        if c.phrases[i].fields["value"] in ("on", "over", "across", "whole", "at"):
            c.use(i)
    return Camera(**fields)


def _relight(c: _Clause, idx: list[int]) -> Op:
    colours: list[tuple[str, str]] = []
    dims: list[float] = []
    brights: list[float] = []
    temps: list[float] = []
    intense = False
    amount = 1.0
    for i in idx:
        p = c.phrases[i]
        c.use(i)
        for col in p.fields.get("colours", []):
            words = col.split()
            if words[0] == "bright" and len(words) > 1:  # "a bright red light": a brighter light in red
                brights.append(1.4)
                col = " ".join(words[1:])
            colours.append((col, p.text))
        dims += p.fields.get("DIM", [])
        brights += p.fields.get("BRIGHT", [])
        temps += p.fields.get("TEMP", [])
        intense |= bool(p.fields.get("INTENSE"))
        amount *= p.fields.get("amount", 1.0)
        for v, unit in p.fields.get("quantities", []):
            c.phrases.append(Phrase("quantity", [f"{v:g}{unit}"], {"value": (v, unit)}))
    for i in c.of("DIM", "BRIGHT", "TEMP", "INTENSE"):
        p = c.phrases[i]
        c.use(i)
        {"DIM": dims, "BRIGHT": brights, "TEMP": temps}.get(p.kind, []).append(p.fields["value"])
        intense |= p.kind == "INTENSE"
    for i in c.of("colours", "target"):
        if i in c.used:
            continue
        for col in c.phrases[i].fields.get("colours", []):
            colours.append((col, c.phrases[i].text))
        c.use(i)
    for i in c.of("TARGET"):
        c.use(i)
    amount *= _amount(c)
    names = list(dict.fromkeys(col for col, _ in colours))
    if len(names) > 1:
        raise c.refuse(names[1:], f"one light colour per light (read {names[0]!r} first); name two lights in "
                       f"two clauses of different regions ('red light from the left, blue light from the right')")
    color = names[0] if names else None
    if color is not None:
        _colour_ok(color, c, color)
    intensity = None
    temperature = None
    direction = -1 if dims and not brights else 1 if brights and not dims else 0
    if dims and brights:
        raise c.refuse(["dim", "bright"], "a light is either dimmer or brighter")
    for i, v, unit in _quantities(c):
        p = c.phrases[i]
        absolute = c.near(i, ("TARGET", "PLACE"), before=True) is not None or direction == 0
        try:
            if unit == "%":
                intensity = percent_intensity(v, 0 if absolute else direction)
            elif unit == "x":
                intensity = round(v, 4)
            elif unit == "k" or (unit == "" and 1500 <= v <= 15000):
                temperature = v
            else:
                raise c.refuse([p.text], "a light takes a percentage ('50%'), a factor ('0.5x') or a colour "
                               "temperature ('3000k')")
        except UnitError as exc:
            raise c.refuse([p.text], str(exc)) from None
        c.use(i)
    if intensity is None and dims:
        intensity = min(dims) ** amount
    elif intensity is None and brights:
        intensity = max(brights) ** amount
    elif intensity is None and intense and color is None:
        intensity = 1.4 ** amount  # "an intense light": brighter
    elif amount != 1.0 and intensity is None and intense:
        pass  # "an extremely intense red light": appendix A's coloured light (the editor's strength range)
    elif amount != 1.0 and intensity is None:
        raise c.refuse([w for p in c.phrases for w in p.fields.get("amount_words", [])] or [c.text],
                       "a coloured light has no strength to scale; give an intensity ('a dim red light', "
                       "'a red light at 50%')")
    if temperature is None and temps:
        temperature = temps[0]
    if color is None and intensity is None and temperature is None:
        words = [c.phrases[i].text for i in idx] or [c.text]
        raise c.refuse(words, "a light change needs a colour ('yellow light'), an intensity ('dim', 'bright', "
                       "'50%') or a temperature ('warm', '3000k')")
    region = "auto"
    for i in c.of("PLACE", "DIR"):
        p = c.phrases[i]
        v = p.fields["value"]
        if v in ("lower", "upper", "whole"):
            region = v
            c.use(i)
        elif p.kind == "DIR" and v in SIDE:
            region = SIDE[v]
            c.notes.append(f"{v}: the robot's {v}, the overhead image's {SIDE[v]}")
            c.use(i)
        elif v in ("from", "under", "over", "above", "on", "across", "side", "at", "all over"):
            c.use(i)
    if intensity is not None:
        intensity = round(min(4.0, max(0.05, intensity)), 3)
    return Relight(color=color, intensity=intensity, temperature=temperature, region=region)


def _resurface(c: _Clause, i: int) -> Op | None:
    """The surface phrase ``i`` as a recolour / pattern, or None when it only names the surface."""
    p = c.phrases[i]
    surface = p.fields["SURFACE"][0]
    colours = list(p.fields.get("colours", []))
    patterns = list(p.fields.get("PATTERN", []))
    scale = None
    for v in p.fields.get("PSCALE", []):
        scale = v
    for v in p.fields.get("SIZE", []):
        scale = {"small": 0.08, "large": 0.3}[v]
    target = c.near(i, ("target",), before=False)
    target_cols: list[str] = []
    if target is not None and target not in c.used:
        target_cols = c.phrases[target].fields.get("colours", [])
        patterns += c.phrases[target].fields.get("PATTERN", [])
        c.use(target)
    # a lone pattern word of the clause ("stripes on the table") is this surface's
    for j in c.of("PATTERN", "PSCALE"):
        if j not in c.used and len(_surfaces(c)) == 1:
            if c.phrases[j].kind == "PATTERN":
                patterns.append(c.phrases[j].fields["value"])
                k = j - 1  # "fine blue and white stripes on the floor": the words before the pattern word
                if k >= 0 and k not in c.used and c.phrases[k].kind == "colours":
                    colours = colours + c.phrases[k].fields["colours"]
                    c.use(k)
                    k -= 1
                if k >= 0 and k not in c.used and c.phrases[k].kind in ("PSCALE", "SIZE"):
                    v = c.phrases[k].fields["value"]
                    scale = v if c.phrases[k].kind == "PSCALE" else {"small": 0.08, "large": 0.3}[v]
                    c.use(k)
            else:
                scale = c.phrases[j].fields["value"]
            c.use(j)
    if target_cols:
        colours = target_cols  # "turn the red mat into dark blue": the colour asked for wins
    elif surface == "mat" and colours == ["pink"] and not patterns:
        colours = []  # "the pink mat": the mat as it is
    if not colours and not patterns:
        free = [j for j in c.of("colours") if j not in c.used and "colours" in c.phrases[j].fields]
        if free and len(_surfaces(c)) == 1 and not c.of("light_np", "person_np", "object_np"):
            colours = c.phrases[free[0]].fields["colours"]
            c.use(free[0])
    if not colours and not patterns:
        return None
    c.use(i)
    for col in colours:
        _colour_ok(col, c, col)
    if patterns:
        pattern = patterns[0]
        if len(colours) >= 2:
            cols = colours[:2]
        elif colours:
            second = "black" if colours[0] in ("white", "cream", "beige", "silver") or colours[0].startswith(("light", "pale")) else "white"
            cols = [colours[0], second]
            c.notes.append(f"{pattern}: one colour named; the second is {second}")
        else:
            cols = ["black", "white"]
            c.notes.append(f"{pattern}: no colours named; black and white")
        if len(colours) > 2:
            raise c.refuse(colours[2:], "a pattern has two colours")
        return Resurface(surface=surface, pattern=pattern, colors=tuple(cols), scale=scale or 0.17)
    if len(colours) > 1:
        raise c.refuse(colours[1:], f"a solid {surface} has one colour; two need a pattern ('a {colours[0]} and "
                       f"{colours[1]} checkered {surface}')")
    if scale is not None:
        raise c.refuse([w for w in p.words if w in ("fine", "coarse", "small", "large", "thin", "wide", "broad",
                                                       "narrow", "big", "bold", "chunky")] or [p.text],
                       "a size needs a pattern ('large checks')")
    return Resurface(surface=surface, color=colours[0])


def _object(c: _Clause, i: int, person: bool) -> Op:
    p = c.phrases[i]
    c.use(i)
    colours = list(p.fields.get("colours", []))
    count = 1
    for v in p.fields.get("COUNT", []):
        count = v
    q = c.near(i, ("quantity",), before=True)
    if q is not None:
        v, unit = c.phrases[q].fields["value"]
        if unit or v != int(v) or not 1 <= v <= 8:
            raise c.refuse([c.phrases[q].text], "a count of things is a whole number from 1 to 8")
        count = int(v)
        c.use(q)
    size = "auto"
    for v in p.fields.get("SIZE", []):
        size = v
    if p.fields.get("amount"):
        raise c.refuse([w for w in p.words if w not in p.fields.get("OBJECT", [])][:2], "an amount does not apply "
                       "to an object (give a size: 'small', 'large', or a count)")
    for j in c.of("SHIRT"):
        c.use(j)
    if person:
        for j in c.of("colours"):
            if j not in c.used and "colours" in c.phrases[j].fields and c.near(j, ("SHIRT",), before=False) is not None:
                colours += c.phrases[j].fields["colours"]
                c.use(j)
    if len(colours) > 1:
        raise c.refuse(colours[1:], "one colour per object")
    color = _colour_ok(colours[0], c, colours[0]) if colours else None
    placement = _placement(c, person)
    if person:
        return AddPerson(color=color, count=count, placement=placement)
    if p.fields.get("UNKNOWN") and not p.fields.get("OBJECT"):
        word = p.fields["UNKNOWN"][0]
        raise c.refuse([word], f"no known object to add (known: {_known()}, a person, or a shape: disc, square, "
                       f"triangle)")
    if p.fields.get("SHAPE"):
        return AddObject(shape=p.fields["SHAPE"][0], color=color, size=size, count=count, placement=placement)
    if p.fields.get("NEAR"):
        word, target = p.fields["NEAR"][0]
        c.notes.append(f"{word}: no sprite; using the {target} sprite")
        return AddObject(target_object=target, color=color, size=size, count=count, placement=placement)
    name = p.fields["OBJECT"][0]
    if p.fields.get("UNKNOWN"):  # "a soccer ball": the words before a known object name it more closely
        name = " ".join(p.fields["UNKNOWN"] + [name])
        c.notes.append(f"{name}: no sprite of its own; using the {manifest_name(name)} sprite")
    return AddObject(target_object=name, color=color, size=size, count=count, placement=placement)


def manifest_name(word: str) -> str:
    from ..editors.sprites import sprite_for
    return sprite_for(word, "distractor").replace("_", " ")


GEO_KINDS = ("RAISE", "LOWER", "CLOSER", "FARTHER", "MOVE", "ROTATE", "ZOOM", "HEIGHT")


def _geometry(c: _Clause) -> Op:
    words = {k: c.of(k) for k in GEO_KINDS + ("DIR", "SPIN", "IN")}
    for k in GEO_KINDS + ("SPIN",):
        c.use(*words[k])
    amount = _amount(c)
    tables = [i for i in _surfaces(c) if c.phrases[i].fields["SURFACE"][0] in ("table", "mat")]
    cams = _cams(c)
    camera_named = bool(c.of("camera_np"))
    dirs = [(i, c.phrases[i].fields["value"]) for i in words["DIR"]]
    subject = "table" if tables and (not camera_named or min(tables) < min(c.of("camera_np"))) else \
        "camera" if camera_named else "none"
    for i in c.of("camera_np"):
        c.use(i)
    for i in tables:
        if i not in c.used and not c.phrases[i].fields.get("colours") and not c.phrases[i].fields.get("PATTERN"):
            c.use(i)
    for i in c.of("TARGET", "PLACE"):
        if c.phrases[i].fields["value"] in ("to", "by", "from", "on", "at", "toward", "towards", "over", "above"):
            c.use(i)
    sign = 0
    if words["RAISE"] or words["CLOSER"] or any(v == "up" for _, v in dirs) or \
            (words["ZOOM"] and (words["IN"] or any(v == "in" for _, v in dirs))):
        sign = 1
    if words["LOWER"] or words["FARTHER"] or any(v == "down" for _, v in dirs) or \
            (words["ZOOM"] and any(v == "out" for _, v in dirs)):
        sign = -1 if sign == 0 else 2
    if sign == 2:
        raise c.refuse([c.phrases[i].text for k in ("RAISE", "CLOSER", "LOWER", "FARTHER") for i in words[k]],
                       "both nearer and farther")
    if subject == "camera" and (words["RAISE"] or words["LOWER"] or any(v in ("up", "down") for _, v in dirs)):
        sign = -sign  # a camera raised is farther from the table
    for i in words["IN"]:
        c.use(i)
    quantities = _quantities(c)
    side = [(i, v) for i, v in dirs if v in ("left", "right", "toward", "away")]
    for i, v in dirs:
        if v in ("up", "down", "in", "out"):
            c.use(i)
    zoom, shift, rotate, center = 1.0, (0.0, 0.0), 0.0, "table"
    cameras: tuple[str, ...] = cams
    about_image = subject == "camera" or (subject == "none" and bool(words["ZOOM"]))
    if about_image:
        center = "image"
    if words["ROTATE"]:
        rotate = DEFAULT_ROTATE * amount
        for i, v, unit in quantities:
            if unit == "deg":
                rotate = v
                c.use(i)
        for i in words["SPIN"]:
            rotate *= c.phrases[i].fields["value"]
        if not cameras:
            cameras = ("overhead",)
            c.notes.append("camera: the overhead camera (the wrist camera moves with the arm)")
        return Geometry(rotate=round(rotate, 3), center="image", cameras=cameras)
    if side:
        if len(side) > 1:
            raise c.refuse([c.phrases[i].text for i, _ in side[1:]], "one direction per move")
        i, v = side[0]
        c.use(i)
        cm = DEFAULT_MOVE_CM * amount
        for j, q, unit in quantities:
            if unit in CM_PER_UNIT:
                cm = q * CM_PER_UNIT[unit]
                c.use(j)
            else:
                raise c.refuse([c.phrases[j].text], "a move is a distance ('5 cm')")
        left = {"left": cm, "right": -cm}.get(v, 0.0)
        away = {"away": cm, "toward": -cm}.get(v, 0.0)
        try:
            dx, dy = camera_shift(left, away)
        except UnitError as exc:
            raise c.refuse([c.phrases[i].text], str(exc)) from None
        if subject == "table":  # the table moved: the scene moves the other way from a camera move
            dx, dy = -dx + 0.0, -dy + 0.0
        if v in SIDE:
            c.notes.append(f"{v}: the robot's {v}, the overhead image's {SIDE[v]}")
        if not cameras:
            cameras = ("overhead",)
            c.notes.append("shift: seen by the overhead camera (the wrist camera moves with the arm)")
        return Geometry(shift=(dx, dy), center="image", cameras=cameras)
    if sign == 0 and words["MOVE"] and not words["HEIGHT"]:
        raise c.refuse([c.phrases[i].text for i in words["MOVE"]], "say where to: left, right, toward or away "
                       "from the robot, closer or farther, up or down ('move the camera 5 cm to the left')")
    if sign == 0 and words["HEIGHT"] and not quantities:
        raise c.refuse([c.phrases[i].text for i in words["HEIGHT"]], "say higher or lower ('raise the table by 3 cm')")
    if sign == 0 and not quantities and words["ZOOM"]:
        sign = 1
    zoom = None
    for i, v, unit in quantities:
        p = c.phrases[i]
        try:
            if unit in CM_PER_UNIT:
                cm = v * CM_PER_UNIT[unit] * (sign or 1)
                zoom = table_zoom(cm)
                c.notes.append(f"{p.text}: {'the camera ' + ('closer' if cm > 0 else 'farther') if about_image else 'the table ' + ('raised' if cm > 0 else 'lowered')} "
                               f"{abs(cm):g} cm = zoom {zoom:g} (the cell's calibration)")
            elif unit == "x" or (unit == "" and 0.5 <= v <= 3.0 and words["ZOOM"]):
                zoom = v if sign >= 0 or v < 1 else 1.0 / v
            elif unit == "%":
                zoom = 1.0 + (sign or 1) * v / 100.0
            else:
                raise c.refuse([p.text], "a table height or camera distance is a length ('3 cm'), a zoom a factor "
                               "('1.2x') or a percentage ('10%')")
        except UnitError as exc:
            raise c.refuse([p.text], str(exc)) from None
        c.use(i)
    if zoom is None:
        base = DEFAULT_ZOOM_IN if sign >= 0 else DEFAULT_ZOOM_OUT
        zoom = round(base ** amount, 3)
        if not about_image:
            cm = zoom_table_cm(zoom)
            beyond = not TABLE_ZOOM[0][1] <= zoom <= TABLE_ZOOM[-1][1]
            c.notes.append(f"zoom {zoom:g} = the table {'raised' if zoom > 1 else 'lowered'} "
                           + (f"beyond the cell's calibrated {cm:+g} cm" if beyond else f"{abs(cm):g} cm in the cell"))
    elif amount != 1.0:
        raise c.refuse([p.text for p in c.phrases if p.kind == "amount"], "an amount and a number at once")
    if subject == "camera" and not cameras:
        cameras = ("overhead",)
        c.notes.append("camera: the overhead camera (the wrist camera moves with the arm)")
    if round(zoom, 4) == 1.0:
        raise c.refuse([c.text], "changes nothing")
    return Geometry(zoom=round(zoom, 4), center=center, cameras=cameras)


# -- a clause -> ops --------------------------------------------------------------------------------
def _read_clause(c: _Clause) -> list[Op]:
    for i in c.of("NOT"):
        raise c.refuse([c.phrases[i].text], "an edit adds or changes things; removing one is not an op")
    unknown = [c.phrases[i].text for i in c.of("UNKNOWN")]
    ops: list[tuple[int, Op]] = []
    cams = _cams(c)
    effects = c.of("effect_np")
    if effects:
        ops.append((effects[0], _camera_effect(c, effects)))
    for i in c.of("person_np"):
        ops.append((i, _object(c, i, person=True)))
    for i in c.of("object_np"):
        ops.append((i, _object(c, i, person=False)))
    geo = [i for k in GEO_KINDS for i in c.of(k)]
    if c.of("light_np") and not c.of("surface_np", "camera_np"):
        # "lower the lights" / "raise the lighting": the light's intensity, not the table
        for i in c.of("RAISE", "LOWER"):
            bright = c.phrases[i].kind == "RAISE"
            c.phrases[i] = Phrase("BRIGHT" if bright else "DIM", c.phrases[i].words, {"value": 1.4 if bright else 0.5})
        geo = [i for k in GEO_KINDS for i in c.of(k)]
    surf_ops = []
    for i in _surfaces(c):
        op = _resurface(c, i)
        if op is not None:
            surf_ops.append((i, op))
    lights = c.of("light_np")
    light_words = c.of("DIM", "BRIGHT", "TEMP") if not geo else []
    if lights or light_words or (c.of("INTENSE") and not ops):
        ops.append(((lights or light_words or c.of("INTENSE"))[0], _relight(c, lights)))
    ops += surf_ops
    if geo:
        ops.append((min(geo), _geometry(c)))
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
            f"table'), an object to add ({_known()}), a person, a table height or camera move ('lower the "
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
        c = _Clause(text_, clean, list(phrases))
        try:
            got = _read_clause(c)
        except ProgramError as exc:
            raise PromptError(f"cannot place {text_!r} in {clean!r}: {exc}") from None
        except PromptError:
            if k >= len(clauses):
                raise
            # "colorize the bottom half with an intense red hue": the next clause completes this one
            c = _Clause(text_ + " " + " ".join(p.text for p in clauses[k]), clean, list(phrases) + list(clauses[k]))
            try:
                got = _read_clause(c)
            except (PromptError, ProgramError):
                got = None
            if not got:
                _read_clause(_Clause(text_, clean, list(phrases)))  # raises the first clause's own refusal
            phrases = list(phrases) + list(clauses[k])
            text_ = c.text
            k += 1
        if not got and previous is not None:
            # a refinement of the clause before ("a red light, from the left")
            merged = _Clause(" ".join(p.text for p in previous + phrases), clean, list(previous) + list(phrases))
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
