"""The heads of a clause that are not geometry: each phrase -> one op, with its modifiers.

A light phrase, or a light adjective alone ("dim", "warm", "brighter") -> ``relight``; a surface
with a colour, a target colour ("to blue") or a pattern -> ``resurface``; an object or a generated
shape -> ``add_object`` (a thing no sprite draws: the nearest sprite, with a notice, or a refusal);
a person -> ``add_person``; a camera effect -> ``camera``. The geometry words are read by
``core/programs/parser_geometry.py``.

Defaults (no number given): dim 0.5, bright 1.4; blur sigma 1.5 px, noise 12 levels, haze 0.45, a
smudge over 15% of the lens.
"""
from __future__ import annotations

from .base import Op
from .camera import Camera
from .grammar import Phrase
from .objects import AddObject, AddPerson
from .parser_clause import SIDE, Clause, amount_of, colour_ok, known_objects, placement_of, quantities_of, surfaces_of
from .relight import Relight
from .resurface import Resurface
from .units import UnitError, percent_intensity


def read_camera_effect(c: Clause, idx: list[int]) -> Op:
    kinds: list[str] = []
    s = 1.0
    for i in idx:
        p = c.phrases[i]
        kinds += p.fields["EFFECT"]
        s *= p.fields.get("amount", 1.0)
        c.use(i)
    s *= amount_of(c)
    fields: dict[str, float] = {}
    for i, v, unit in quantities_of(c):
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


def read_light(c: Clause, idx: list[int]) -> Op:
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
    amount *= amount_of(c)
    names = list(dict.fromkeys(col for col, _ in colours))
    if len(names) > 1:
        raise c.refuse(names[1:], f"one light colour per light (read {names[0]!r} first); name two lights in "
                       f"two clauses of different regions ('red light from the left, blue light from the right')")
    color = names[0] if names else None
    if color is not None:
        colour_ok(color, c, color)
    intensity = None
    temperature = None
    direction = -1 if dims and not brights else 1 if brights and not dims else 0
    if dims and brights:
        raise c.refuse(["dim", "bright"], "a light is either dimmer or brighter")
    for i, v, unit in quantities_of(c):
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


def read_surface(c: Clause, i: int) -> Op | None:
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
        if j not in c.used and len(surfaces_of(c)) == 1:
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
        if free and len(surfaces_of(c)) == 1 and not c.of("light_np", "person_np", "object_np"):
            colours = c.phrases[free[0]].fields["colours"]
            c.use(free[0])
    if not colours and not patterns:
        return None
    c.use(i)
    for col in colours:
        colour_ok(col, c, col)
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


def read_object(c: Clause, i: int, person: bool) -> Op:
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
    color = colour_ok(colours[0], c, colours[0]) if colours else None
    placement = placement_of(c, person)
    if person:
        return AddPerson(color=color, count=count, placement=placement)
    if p.fields.get("UNKNOWN") and not p.fields.get("OBJECT"):
        word = p.fields["UNKNOWN"][0]
        raise c.refuse([word], f"no known object to add (known: {known_objects()}, a person, or a shape: disc, square, "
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
