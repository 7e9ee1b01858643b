"""One clause of a typed prompt being read, and the modifiers its heads read (core/programs/parser.py).

A clause is the grammar's phrases (core/programs/grammar.py) with a record of which are used: a
phrase no head or modifier uses is refused by name, so nothing a prompt says is dropped.

Modifiers attach to the head of their clause: colours (a light's, a surface's, a person's shirt),
counts, sizes, placements, directions, quantities with units and amounts ("a bit" = half the
change, "much" / "very" = twice it, on a log scale for factors: dim 0.5 -> a bit 0.71 -> much 0.25).
Units and sides go through ``core/programs/units.py`` (the cell's calibrations; left / right are the
robot's).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..editors.colors import parse_color
from ..editors.sprites import manifest
from ..factors import FactorError
from .grammar import Phrase


class PromptError(FactorError):
    """A typed prompt the offline parser cannot place (the message names the word and what it knows)."""


SIDE = {"left": "right", "right": "left"}  # the robot's side -> the overhead image's side (units.py)


def known_objects() -> str:
    """The sprites an object can be (for a refusal's "known: ..." list)."""
    return ", ".join(n.replace("_", " ") for n in manifest() if n != "person")


@dataclass
class Clause:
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


# -- the modifiers a head reads ------------------------------------------------------------------
def amount_of(c: Clause) -> float:
    """The clause's free amount words ("a bit" 0.5, "much" 2), multiplied; marks them used."""
    a = 1.0
    for i in c.of("amount"):
        a *= c.phrases[i].fields["amount"]
        c.use(i)
    return a


def quantities_of(c: Clause) -> list[tuple[int, float, str]]:
    return [(i, *c.phrases[i].fields["value"]) for i in c.of("quantity")]


def cameras_of(c: Clause) -> tuple[str, ...]:
    out = []
    for i in c.of("camera_np"):
        for name in c.phrases[i].fields.get("CAMNAME", []):
            if name not in out:
                out.append(name)
    return tuple(out)


def colour_ok(name: str, c: Clause, word: str) -> str:
    try:
        parse_color(name)
    except FactorError:
        raise c.refuse([word], f"unknown colour {name!r}") from None
    return name


def placement_of(c: Clause, person: bool) -> str:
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


def surfaces_of(c: Clause) -> list[int]:
    return c.of("surface_np")
