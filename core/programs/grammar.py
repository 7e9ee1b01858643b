"""The prompt language: a vocabulary (every word a prompt may use, by kind) and a Lark grammar of
the phrases built from it. ``core/programs/parser.py`` (with its ``parser_*`` modules) turns the
phrases into ops.

Reading a prompt is three explicit steps:

1. **Words -> tokens** (:func:`tokens`): the longest vocabulary entry at each position wins
   ("trash can", "out of focus", "a bit", "salt and pepper"); numbers keep their unit ("2 cm",
   "50%", "1.3x", "3000k", "10 deg"). A word no entry knows is an ``UNKNOWN`` token: the parser
   refuses it by name (or, for a thing to add, names the nearest known object it uses instead).
2. **Tokens -> phrases** (:data:`GRAMMAR`, Lark's Earley parser): clauses separated by commas,
   "and", "with", "then", ...; in a clause, noun phrases with their modifiers (``object_np``: count,
   amount, size, colours and an object; ``person_np``; ``surface_np``: colours, pattern, surface;
   ``light_np``: colours and light adjectives before a light noun; ``effect_np``), colour targets
   ("to dark blue"), quantities, placements, directions and camera names.
3. **Phrases -> ops** (``parser.py``): each phrase is the op it heads or a modifier of one; a
   phrase that fits no op of its clause is refused by name. Nothing is dropped.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

from lark import Lark, Token, Tree
from lark.exceptions import LarkError
from lark.lexer import Lexer

from ..editors.colors import COLORS
from ..editors.sprites import manifest

# -- the vocabulary: word (or phrase) -> (token kind, value) ----------------------------------------
SURFACES = {"mat": "mat", "mats": "mat", "tablecloth": "mat", "background": "mat", "platform": "mat",
            "surface": "mat", "table": "table", "tabletop": "table", "table top": "table", "desk": "table",
            "floor": "floor", "ground": "floor", "carpet": "floor", "rug": "floor"}
PATTERNS = {"checker": "checker", "checkered": "checker", "checkerboard": "checker", "chequered": "checker",
            "checked": "checker", "checkers": "checker", "checks": "checker", "plaid": "checker", "tiled": "checker", "tiles": "checker",
            "patterned": "checker", "pattern": "checker", "stripes": "stripes", "striped": "stripes",
            "stripy": "stripes", "stripe": "stripes", "speckled": "noise", "mottled": "noise", "marble": "noise",
            "marbled": "noise", "granite": "noise", "camouflage": "noise", "spotted": "noise", "textured": "noise",
            "texture": "noise", "noisy texture": "noise"}
PATTERN_SCALE = {"fine": 0.08, "thin": 0.08, "narrow": 0.08, "dense": 0.08, "coarse": 0.3, "wide": 0.3,
                 "broad": 0.3, "bold": 0.3, "chunky": 0.3}  # the pattern's period / the surface's width
SIZE_SCALE = {"small": 0.08, "large": 0.3}  # "small checks", "large stripes": a size word in a surface phrase
SHAPES = {"disc": "disc", "disk": "disc", "circle": "disc", "square": "square", "rectangle": "square",
          "cube": "square", "block": "square", "triangle": "triangle"}
# things no sprite draws, and the sprite that stands in for them (the parser says so in a notice)
NEAREST = {"vase": "bottle", "jar": "cup", "glass": "cup", "can": "cup", "soda can": "cup", "tin": "cup",
           "bowl": "cup", "thermos": "bottle", "flask": "bottle", "jug": "bottle", "apple": "ball", "toy": "ball", "football": "ball", "basketball": "ball",
           "sphere": "ball", "bag": "box", "backpack": "box", "parcel": "box", "monitor": "laptop",
           "keyboard": "laptop", "tablet": "book", "phone": "book", "magazine": "book", "folder": "book",
           "flower": "plant", "flowers": "plant", "bucket": "trash can", "basket": "trash can",
           "lamp post": "candle", "lantern": "candle"}
PERSON_WORDS = ("person", "persons", "human", "humans", "man", "men", "woman", "women", "people", "someone",
                "worker", "workers", "child", "children", "operator", "bystander", "bystanders", "somebody",
                "a crowd")
SHIRT_WORDS = ("shirt", "shirts", "t-shirt", "t-shirts", "clothes", "clothing", "jacket", "jackets", "sweater", "sweaters", "hoodie", "coat", "coats", "outfit", "outfits", "uniform", "uniforms")
LIGHT_WORDS = ("lighting", "light", "lights", "lamp", "lamps", "illumination", "illuminate", "illuminated", "lit",
               "hue", "tint", "tinted", "glow", "colorize", "colourise", "colorise", "colourize", "color tone",
               "colour tone", "tone", "sunlight", "spotlight", "lightbulb", "bulb", "light source", "room light",
               "ceiling light", "lamp light")
DIM = {"dim": 0.5, "dimmer": 0.5, "dimmed": 0.5, "darker": 0.5, "darken": 0.5, "darkened": 0.5, "gloomy": 0.45,
       "dusk": 0.45, "low": 0.55, "dark": 0.35, "night": 0.3, "pitch dark": 0.2, "pitch black": 0.2,
       "blackout": 0.15, "night time": 0.3, "nighttime": 0.3, "reduce": 0.5, "reduced": 0.5, "decrease": 0.5,
       "decreased": 0.5, "off": 0.15, "switched off": 0.15, "turned off": 0.15, "weak": 0.6, "weaker": 0.6, "dull": 0.6, "murky": 0.45, "shadowy": 0.5}
BRIGHT = {"bright": 1.4, "brighter": 1.4, "brighten": 1.4, "brightened": 1.4, "strong": 1.6, "stronger": 1.6,
          "harsh": 1.8, "glare": 1.8, "increase": 1.4, "increased": 1.4, "boost": 1.4, "boosted": 1.4, "glaring": 1.8, "blinding": 2.2, "dazzling": 2.2}
INTENSE = ("intense", "vivid", "saturated", "deeply")  # appendix A's "extremely intense" coloured light
TEMPERATURE = {"warm": 3000.0, "warmer": 3000.0, "tungsten": 2700.0, "incandescent": 2700.0, "candlelight": 1900.0,
               "sunset": 2500.0, "cool": 8000.0, "cooler": 8000.0, "cold": 9000.0, "daylight": 6500.0,
               "fluorescent": 5000.0, "overcast": 7500.0}
EFFECTS = {"blur": "blur", "blurry": "blur", "blurred": "blur", "blurrier": "blur", "defocus": "blur",
           "defocused": "blur", "unfocused": "blur", "out of focus": "blur", "soft focus": "blur",
           "noise": "noise", "noisy": "noise", "grain": "noise", "grainy": "noise", "static": "noise",
           "salt and pepper": "noise", "sensor noise": "noise", "overexposed": "over", "overexposure": "over",
           "over exposed": "over", "washed out": "over", "underexposed": "under", "underexposure": "under",
           "under exposed": "under", "fog": "haze", "foggy": "haze", "haze": "haze", "hazy": "haze",
           "mist": "haze", "misty": "haze", "smoke": "haze", "smoky": "haze", "steam": "haze", "smudge": "occlusion",
           "smudged": "occlusion", "smear": "occlusion", "smeared": "occlusion", "dirty": "occlusion",
           "dirt": "occlusion", "occluded": "occlusion", "occlusion": "occlusion", "obstructed": "occlusion",
           "partly covered": "occlusion", "fingerprint": "occlusion", "stain": "occlusion"}
COUNTS = {"a": 1, "an": 1, "one": 1, "single": 1, "two": 2, "a pair of": 2, "pair of": 2, "a couple of": 2,
          "couple of": 2, "both": 2, "three": 3, "four": 4, "five": 5, "six": 6, "seven": 7, "eight": 8,
          "several": 3, "a few": 3, "few": 3, "many": 5, "lots of": 5, "a lot of": 5, "multiple": 3, "some": 2}
SIZES = {"large": "large", "big": "large", "huge": "large", "tall": "large", "giant": "large", "enormous": "large",
         "oversized": "large", "small": "small", "tiny": "small", "little": "small", "mini": "small",
         "miniature": "small"}
AMOUNTS = {"a bit": 0.5, "a little": 0.5, "a little bit": 0.5, "a tad": 0.5, "slightly": 0.5, "slight": 0.5,
           "somewhat": 0.5, "a touch": 0.5, "mildly": 0.5, "mild": 0.5, "faint": 0.5, "faintly": 0.5,
           "subtle": 0.5, "subtly": 0.5, "lightly": 0.5, "much": 2.0, "a lot": 2.0, "very": 2.0, "heavily": 2.0,
           "heavy": 2.0, "thick": 2.0, "extremely": 2.0, "strongly": 2.0, "really": 2.0,
           "significantly": 2.0, "considerably": 2.0, "way": 2.0, "far": 2.0, "badly": 2.0, "severely": 2.0}
RAISE = ("raise", "raised", "raising", "higher", "elevate", "elevated", "taller", "lift", "lifted")
LOWER = ("lower", "lowered", "lowering", "drop", "dropped", "shorter")
CLOSER = ("closer", "nearer")
FARTHER = ("farther", "further", "farther away", "further away")
MOVE = ("move", "moved", "moving", "shift", "shifted", "shifting", "offset", "pan", "panned", "displace",
        "displaced", "slide", "slid", "nudge", "nudged", "push", "pushed")
ROTATE = ("rotate", "rotated", "tilt", "tilted", "roll", "rolled")
CLOCKWISE = {"clockwise": -1, "counterclockwise": 1, "anticlockwise": 1, "counter-clockwise": 1, "anti-clockwise": 1}
ZOOM = ("zoom", "zoomed", "zooming", "magnify", "magnified")
HEIGHT = ("height", "level")
CAMERA = ("camera", "cameras", "view", "viewpoint", "lens", "image", "picture", "shot", "frame")
CAMNAMES = {"overhead": "overhead", "top": "overhead", "top-down": "overhead", "scene camera": "overhead",
            "wrist": "wrist", "gripper camera": "wrist", "hand camera": "wrist", "wrist-mounted": "wrist"}
DIRS = {"left": "left", "right": "right", "up": "up", "upward": "up", "upwards": "up", "down": "down",
        "downward": "down", "downwards": "down", "toward the robot": "toward", "towards the robot": "toward",
        "away from the robot": "away", "out": "out"}
PLACES = {"on": "on", "onto": "on", "on top of": "on", "atop": "on", "edge": "edge", "the edge of": "edge",
          "border": "edge", "beside": "beside", "next to": "beside", "near": "beside", "close to": "beside",
          "by": "by", "around": "beside", "behind": "behind", "in the background": "behind", "far side": "behind",
          "back": "behind", "the back of": "behind", "in front of": "front", "in front": "front", "front": "front",
          "in the foreground": "front", "near side": "front", "foreground": "front", "side": "side",
          "sides": "side", "bottom half": "lower", "lower half": "lower", "top half": "upper",
          "upper half": "upper", "whole": "whole", "entire": "whole", "everywhere": "whole", "all over": "whole",
          "from": "from", "under": "under", "underneath": "under", "beneath": "under", "across": "across",
          "above": "above", "over": "over", "at": "at"}
TARGET = ("to", "into", "turns", "becomes", "become")
NEGATION = ("no", "not", "without", "remove", "removed", "delete", "take away", "less")
# function words: they carry no change of their own (the verbs and articles of a request)
FUNCTION = set("""the of it its is are be make made making add added adding put place placed insert inserted
    show shows showing have has there some more change changed changes turn turned turns set scene please
    all this that these those as so new different kind sort like sitting standing lying stands sits appear
    appears visible instead than color colour colored coloured shade now make let bring introduce appearing
    include including includes which who watching looking walking working also just then get gets got
    recolour recolor repaint paint painted repainted cover covered give given use using same while being
    each every whole entire everything modify modified alter altered replace replaced apply applied
    preserve keep keeping other aspects composition details objects object thing things only should
    realistically seamlessly fitting existing covering covers
    simulate simulating portion part contains containing look looks looking room specifically interacting realistic seamless environment
    amount degrees""".split())


class Word(Token):
    """A token that also carries what its words mean (``meta``: a number and unit, a colour, ...)."""


@dataclass(frozen=True)
class Vocab:
    """token kind -> {phrase: value}; multi-word phrases first when lexing."""

    kinds: dict[str, dict[str, Any]]
    longest: int

    def lookup(self, phrase: str) -> tuple[str, Any] | None:
        for kind, table in self.kinds.items():
            if phrase in table:
                return kind, table[phrase]
        return None


@lru_cache(maxsize=1)
def vocab() -> Vocab:
    objects: dict[str, str] = {}
    for name, entry in manifest().items():
        if name == "person":
            continue
        for w in entry["words"] + [name.replace("_", " ")]:
            objects[w] = w
            objects[w + "s"] = w
            objects[w + "es"] = w
    near = {}
    for w, target in NEAREST.items():
        near[w] = (w, target)
        near[w + "s"] = (w, target)
        near[w + "es"] = (w, target)
    kinds: dict[str, dict[str, Any]] = {
        # order matters only where a phrase is in two tables: the first wins
        "EFFECT": dict(EFFECTS),
        "COUNT": dict(COUNTS),
        "AMOUNT": dict(AMOUNTS),
        "PSCALE": dict(PATTERN_SCALE),
        "OBJECT": objects,
        "NEAR": near,
        "SHAPE": {**SHAPES, **{k + "s": v for k, v in SHAPES.items()}},
        "PERSON": {w: w for w in PERSON_WORDS},
        "SHIRT": {w: w for w in SHIRT_WORDS},
        "CAMNAME": dict(CAMNAMES),
        "SURFACE": dict(SURFACES),
        "PATTERN": dict(PATTERNS),
        "LIGHT": {w: w for w in LIGHT_WORDS},
        "DIM": dict(DIM),
        "BRIGHT": dict(BRIGHT),
        "INTENSE": {w: w for w in INTENSE},
        "TEMP": dict(TEMPERATURE),
        "RAISE": {w: w for w in RAISE},
        "LOWER": {w: w for w in LOWER},
        "CLOSER": {w: w for w in CLOSER},
        "FARTHER": {w: w for w in FARTHER},
        "MOVE": {w: w for w in MOVE},
        "ROTATE": {w: w for w in ROTATE},
        "SPIN": dict(CLOCKWISE),
        "ZOOM": {w: w for w in ZOOM},
        "HEIGHT": {w: w for w in HEIGHT},
        "CAMERA": {w: w for w in CAMERA},
        "DIR": dict(DIRS),
        "SIZE": dict(SIZES),
        "PLACE": dict(PLACES),
        "TARGET": {w: w for w in TARGET},
        "NOT": {w: w for w in NEGATION},
        "AND": {"and": "and"},
        "WITH": {"with": "with", "wearing": "wearing", "dressed in": "wearing"},
        "IN": {"in": "in"},
        "SEP": {",": ",", ";": ";", "+": "+", "then": "then", "and then": "then", "plus": "plus", "also": "also",
                "as well as": "and", "while": "while", "along with": "with", "together with": "with"},
        "FUNC": {w: w for w in FUNCTION},
    }
    longest = max(len(p.split()) for t in kinds.values() for p in t)
    return Vocab(kinds, longest)


_WORD = re.compile(r"#[0-9a-f]{6}\b|\d+(?:\.\d+)?\s*(?:%|percent\b|per cent\b|x\b|times\b|k\b|kelvin\b|deg\b|degrees?\b|°"
                   r"|cm\b|centimet(?:er|re)s?\b|mm\b|millimet(?:er|re)s?\b|m\b|met(?:er|re)s?\b|in\b|inch(?:es)?\b)?"
                   r"|[a-z]+(?:-[a-z]+)*|[,;+]")
UNITS = {"%": "%", "percent": "%", "per cent": "%", "x": "x", "times": "x", "k": "k", "kelvin": "k", "deg": "deg",
         "degree": "deg", "degrees": "deg", "°": "deg", "cm": "cm", "mm": "mm", "m": "m", "in": "in", "inch": "in",
         "inches": "in"}


def _unit(raw: str) -> str:
    raw = raw.strip()
    if raw.startswith("centimet"):
        return "cm"
    if raw.startswith("millimet"):
        return "mm"
    if raw.startswith("met"):
        return "m"
    return UNITS.get(raw, "")


def tokens(text: str) -> list[Token]:
    """Words -> Lark tokens (``type`` the kind, ``value`` the words as typed, ``.meta`` the value)."""
    v = vocab()
    raw = _WORD.findall(text.lower())
    out: list[Token] = []
    i = 0
    while i < len(raw):
        w = raw[i]
        m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*(.*)", w)
        if m:
            tok = Word("NUM", w.strip())
            tok.meta = (float(m.group(1)), _unit(m.group(2)))  # type: ignore[attr-defined]
            out.append(tok)
            i += 1
            continue
        if w.startswith("#"):
            tok = Word("COLOR", w)
            tok.meta = w  # type: ignore[attr-defined]
            out.append(tok)
            i += 1
            continue
        found = None
        for n in range(min(v.longest, len(raw) - i), 0, -1):
            phrase = " ".join(raw[i:i + n])
            if n == 1 and phrase in COLORS:
                break
            hit = v.lookup(phrase)
            if hit is not None:
                found = (n, phrase, hit)
                break
        if found is None and w in COLORS:
            found = (1, w, ("COLOR", "grey" if w == "gray" else w))
        if found is None:
            tok = Word("UNKNOWN", w)
            tok.meta = w  # type: ignore[attr-defined]
            out.append(tok)
            i += 1
            continue
        n, phrase, (kind, value) = found
        tok = Word(kind, phrase)
        tok.meta = value  # type: ignore[attr-defined]
        out.append(tok)
        i += n
    return _colour_modifiers(out)


CMODS = ("light", "pale", "dark", "deep", "bright", "vivid", "pastel")


def _colour_modifiers(toks: list[Token]) -> list[Token]:
    """"light" / "dark" / "pale" / "bright" right before a colour modify it ("light blue"); elsewhere
    they keep their own kind ("a light", "dark", "bright")."""
    out = []
    for k, t in enumerate(toks):
        nxt = toks[k + 1] if k + 1 < len(toks) else None
        if str(t) in CMODS and nxt is not None and (nxt.type == "COLOR" or (str(nxt) in CMODS and k + 2 < len(toks)
                                                                           and toks[k + 2].type == "COLOR")):
            m = Word("CMOD", str(t))
            m.meta = str(t)  # type: ignore[attr-defined]
            out.append(m)
        else:
            out.append(t)
    return out


KINDS = ("NUM", "COLOR", "CMOD", "UNKNOWN", "EFFECT", "COUNT", "AMOUNT", "OBJECT", "NEAR", "SHAPE", "PERSON", "SHIRT",
         "CAMNAME", "SURFACE", "PATTERN", "PSCALE", "LIGHT", "DIM", "BRIGHT", "INTENSE", "TEMP", "RAISE", "LOWER", "CLOSER",
         "FARTHER", "MOVE", "ROTATE", "SPIN", "ZOOM", "HEIGHT", "CAMERA", "DIR", "SIZE", "PLACE", "TARGET", "NOT",
         "AND", "WITH", "IN", "SEP", "FUNC")

GRAMMAR = r"""
// Every phrase costs one (priority -1): of the readings of a clause, the one with the fewest
// phrases wins, i.e. noun phrases take all the modifiers next to them ("two green mugs").
start: _sep? clause (_sep clause)* _sep?
_sep: (SEP | AND | WITH)+
clause: _part+

_part: object_np | person_np | surface_np | light_np | effect_np | target | camera_np | free | lone
free.-1: colours | amount | quantity    // a colour, amount or number outside a noun phrase

lone.-1: COUNT | SIZE | DIR | PLACE | RAISE | LOWER | CLOSER | FARTHER | MOVE | ROTATE | SPIN | ZOOM | HEIGHT
     | DIM | BRIGHT | INTENSE | TEMP | PATTERN | PSCALE | NOT | UNKNOWN | FUNC | SHIRT | IN | TARGET | CMOD

colour: CMOD* COLOR
colours: colour (AND colour)?
amount: AMOUNT+

object_np.-1: _objmod* (UNKNOWN* OBJECT | SHAPE | NEAR) | _objmod+ UNKNOWN   // "a soccer ball"; "a red dog"
_objmod: COUNT | amount | SIZE | colours
person_np.-1: (COUNT | colours)* PERSON _shirt?
_shirt: (WITH | IN) (FUNC | COUNT)? colours SHIRT?
surface_np.-1: (colours | PATTERN | PSCALE | SIZE | COUNT)* SURFACE
light_np.-1: (colours | DIM | BRIGHT | INTENSE | TEMP | amount | quantity | COUNT)* LIGHT
effect_np.-1: amount? EFFECT
target.-1: TARGET FUNC? COUNT? colours PATTERN?
quantity: NUM
camera_np.-1: CAMNAME CAMERA? | CAMERA

%declare NUM COLOR CMOD UNKNOWN EFFECT COUNT AMOUNT OBJECT NEAR SHAPE PERSON SHIRT CAMNAME SURFACE PATTERN PSCALE
%declare LIGHT DIM BRIGHT INTENSE TEMP RAISE LOWER CLOSER FARTHER MOVE ROTATE SPIN ZOOM HEIGHT CAMERA DIR
%declare SIZE PLACE TARGET NOT AND WITH IN SEP FUNC
"""


class _TokenList(Lexer):
    def __init__(self, lexer_conf: Any) -> None:
        pass

    def lex(self, data: Any):  # type: ignore[override]
        yield from data


@lru_cache(maxsize=1)
def parser() -> Lark:
    return Lark(GRAMMAR, parser="earley", lexer=_TokenList, ambiguity="resolve", propagate_positions=False)


# -- phrases --------------------------------------------------------------------------------------
@dataclass
class Phrase:
    """One phrase of a clause: ``kind`` (a rule name, or a token kind for a lone word), its tokens
    (the words it covers, as typed) and what the grammar read (``fields``)."""

    kind: str
    words: list[str]
    fields: dict[str, Any] = field(default_factory=dict)

    @property
    def text(self) -> str:
        return " ".join(self.words)


def _flat(node: Any) -> list[Token]:
    if isinstance(node, Token):
        return [node]
    out: list[Token] = []
    for c in node.children:
        out.extend(_flat(c))
    return out


def _colours(node: Tree) -> list[str]:
    out = []
    for c in node.children:
        if isinstance(c, Tree) and c.data == "colour":
            words = [str(t) for t in c.children]
            base = c.children[-1].meta  # type: ignore[union-attr]
            out.append(" ".join(words[:-1] + [base]))
    return out


def _phrase(node: Any) -> Phrase:
    if isinstance(node, Tree) and node.data in ("lone", "free"):
        node = node.children[0]
    if isinstance(node, Token):
        return Phrase(node.type, [str(node)], {"value": getattr(node, "meta", str(node))})
    toks = _flat(node)
    words = [str(t) for t in toks]
    f: dict[str, Any] = {}
    for c in node.children:
        if isinstance(c, Tree) and c.data == "colours":
            f.setdefault("colours", []).extend(_colours(c))
        elif isinstance(c, Tree) and c.data == "amount":
            f["amount"] = f.get("amount", 1.0) * math.prod(t.meta for t in c.children)
            f.setdefault("amount_words", []).extend(str(t) for t in c.children)
        elif isinstance(c, Tree) and c.data == "quantity":
            f.setdefault("quantities", []).append(c.children[0].meta)
        elif isinstance(c, Token):
            f.setdefault(c.type, []).append(getattr(c, "meta", str(c)))
    if node.data == "amount":
        f["amount"] = math.prod(t.meta for t in node.children)
        f["amount_words"] = [str(t) for t in node.children]
    if node.data == "quantity":
        f["value"] = node.children[0].meta
    if node.data == "colours":
        f["colours"] = _colours(node)
    return Phrase(str(node.data), words, f)


def parse(text: str) -> list[list[Phrase]]:
    """Prompt -> clauses, each a list of phrases (raises GrammarError naming the words)."""
    toks = tokens(text)
    out: list[list[Phrase]] = []
    for segment in _segments(toks):  # the grammar's own separators, cut first: Earley is cubic in length
        try:
            tree = parser().parse(segment)
        except LarkError as exc:
            raise GrammarError(f"the phrase structure of {text!r} could not be read ({type(exc).__name__})") from None
        out += [[_phrase(p) for p in clause.children] for clause in tree.children if isinstance(clause, Tree)]
    return out


def _segments(toks: list[Token]) -> list[list[Token]]:
    """Cut at the separators that cannot be inside a phrase: every SEP, an "and" not between two
    colours, a "with" not followed by a shirt colour ("two people with red shirts")."""
    segs: list[list[Token]] = [[]]
    for k, t in enumerate(toks):
        prev = toks[k - 1].type if k else ""
        nxt = toks[k + 1].type if k + 1 < len(toks) else ""
        cut = t.type == "SEP" or (t.type == "AND" and not (prev == "COLOR" and nxt in ("COLOR", "CMOD"))) or \
            (t.type == "WITH" and not any(x.type == "SHIRT" for x in toks[k + 1:k + 5]))
        if cut:
            if segs[-1]:
                segs.append([])
            continue
        segs[-1].append(t)
    return [s for s in segs if s]


class GrammarError(ValueError):
    """A prompt whose words form no clause the grammar knows."""


__all__ = ["GRAMMAR", "Phrase", "GrammarError", "parse", "tokens", "vocab", "NEAREST", "KINDS"]
