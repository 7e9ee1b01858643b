"""Free-form edit prompts -> a Factor, so that a prompt typed in the dashboard works offline.

``interpret_prompt("make the light yellow")`` returns the Factor (category and params inferred from
the words; the typed text becomes every camera's prompt and the critic's instruction) and one line
saying what was understood, e.g. ``understood: lighting, target_color=yellow``. A prompt it cannot
read raises :class:`PromptError` with a one-line explanation of what it understands.

Rules, first match wins:

1. a person word (person, human, man, woman, people, someone) -> ``person``;
2. a known object (the sprite set's words: trash can, laptop, candle, cup, bottle, box, ball, plant,
   book, ...) -> ``distractor`` with ``target_object``, ``size`` (large/big/huge vs small/tiny/little;
   otherwise the object's usual size) and the colour if one is named;
   (an add/put/place/insert prompt naming no known object is an error, not a mat or light change);
3. a height/zoom word (height, zoom, taller, higher, lower, raise, closer) -> ``geometry`` with ``zoom``
   (a number like ``1.3``, ``1.3x`` or ``30%``; default 1.15) and the colour (default pale grey);
4. a lighting word (light, lighting, lamp, illumination, hue, tint, glow, colorize) -> ``lighting``;
   "light" directly before a colour ("light blue") is a colour modifier, not lighting;
5. a surface word (mat, background, table, tablecloth, surface) -> ``background``.

Lighting and background need a colour (``red``, ``pale grey``, ``#ffcc00``; see ``colors.COLORS``).
"""
from __future__ import annotations

import re
from typing import Sequence

from ..factors import Factor, FactorError, make_factor
from .colors import COLORS, MODIFIERS
from .sprites import manifest

PERSON_WORDS = ("person", "human", "man", "woman", "people", "someone", "worker", "child")
GEOMETRY_WORDS = ("height", "zoom", "taller", "higher", "lower", "raise", "closer", "elevat")
LIGHT_WORDS = ("lighting", "light", "lights", "lamp", "illumination", "illuminate", "lit", "hue", "tint",
               "glow", "colorize", "colourise", "colorise", "colourize", "tone")
SURFACE_WORDS = ("mat", "background", "table", "tablecloth", "surface", "platform")
LARGE_WORDS = ("large", "big", "huge", "tall", "giant")
SMALL_WORDS = ("small", "tiny", "little", "mini")


class PromptError(FactorError):
    """A typed prompt the procedural editor cannot interpret (the message says what it understands)."""


def _words(text: str) -> list[str]:
    return re.findall(r"#[0-9a-f]{6}|[a-z]+|\d+(?:\.\d+)?%?x?", text.lower())


def _find_color(words: list[str]) -> str | None:
    """The colour the prompt asks for: the one after "to"/"into" if any, else the first, ignoring
    the "pink" of "the pink mat" (the mat's nominal colour, as in appendix A's prompts)."""
    found = []  # (index, colour phrase)
    for i, w in enumerate(words):
        if w.startswith("#"):
            found.append((i, w))
        elif w in COLORS:
            mods = []
            j = i - 1
            while j >= 0 and words[j] in MODIFIERS and not (words[j] == "light" and j > 0 and words[j - 1] in COLORS):
                mods.insert(0, words[j])
                j -= 1
            found.append((j + 1, " ".join(mods + ["grey" if w == "gray" else w])))
    found = [f for f in found if not (f[1] == "pink" and f[0] + 1 < len(words) and words[f[0] + 1] == "mat")]
    for i, phrase in found:
        if i > 0 and words[i - 1] in ("to", "into", "becomes", "turns"):
            return phrase
    return found[0][1] if found else None


def _has(words: list[str], vocab: Sequence[str]) -> bool:
    return any(w in vocab or any(w.startswith(v) for v in vocab if len(v) > 5) for w in words)


def _lighting_word(words: list[str]) -> bool:
    for i, w in enumerate(words):
        if w in LIGHT_WORDS:
            nxt = words[i + 1] if i + 1 < len(words) else ""
            if w == "light" and (nxt in COLORS or nxt in MODIFIERS):
                continue  # "light blue": a colour
            return True
    return False


def _find_object(text: str) -> str | None:
    """The longest sprite word in the text ("scented candle" beats "candle"), as the user wrote it."""
    best = None
    for name, entry in manifest().items():
        if name == "person":
            continue
        for word in entry["words"]:
            if re.search(rf"\b{re.escape(word)}s?\b", text) and (best is None or len(word) > len(best)):
                best = word
    return best


def _find_zoom(words: list[str]) -> float | None:
    for w in words:
        m = re.fullmatch(r"(\d+(?:\.\d+)?)(%?)(x?)", w)
        if not m:
            continue
        v = float(m.group(1))
        if m.group(2):
            v = 1 + v / 100
        if 1.0 < v <= 3.0:
            return v
    return None


def _slug(*parts: object) -> str:
    return re.sub(r"[^a-z0-9]+", "_", "_".join(str(p) for p in parts if p).lower()).strip("_") or "typed"


def interpret_prompt(text: str, cameras: Sequence[str] = ("overhead", "wrist"),
                     name: str | None = None) -> tuple[Factor, str]:
    """Typed prompt -> (Factor, "understood: <category>, key=value, ...") or PromptError."""
    if not isinstance(text, str) or not text.strip():
        raise PromptError("empty prompt: describe one change, e.g. 'yellow light' or 'purple mat'")
    clean = " ".join(text.split()).replace("<", "(").replace(">", ")")  # no template variables
    low = clean.lower()
    words = _words(low)
    color = _find_color(words)
    obj = _find_object(low)
    params: dict[str, object]
    if _has(words, PERSON_WORDS):
        category, params = "person", {}
        if color:
            params["target_color"] = color  # the shirt
        default_name = "person"
    elif obj is not None:
        category = "distractor"
        size = "large" if _has(words, LARGE_WORDS) else "small" if _has(words, SMALL_WORDS) else None
        if size is None:
            from .sprites import sprite_for
            size = manifest()[sprite_for(obj, category)]["size"]
        params = {"target_object": obj, "size": size}
        if color:
            params["target_color"] = color
        default_name = _slug(obj, color)
    elif re.search(r"\b(add|put|place|insert)\b", low) and not _lighting_word(words):
        known = ", ".join(n.replace("_", " ") for n in manifest() if n != "person")
        raise PromptError(f"cannot interpret {clean!r}: no known object to add (known: {known}, or a person)")
    elif _has(words, GEOMETRY_WORDS):
        category = "geometry"
        params = {"target_color": color or "pale grey", "zoom": _find_zoom(words) or 1.15}
        default_name = "table_height"
    elif _lighting_word(words):
        if not color:
            raise PromptError(f"cannot interpret {clean!r}: a lighting change needs a colour, e.g. 'yellow light'")
        category, params, default_name = "lighting", {"target_color": color}, _slug("light", color)
    elif _has(words, SURFACE_WORDS):
        if not color:
            raise PromptError(f"cannot interpret {clean!r}: a mat/background change needs a colour, e.g. 'purple mat'")
        category, params, default_name = "background", {"target_color": color}, _slug("mat", color)
    else:
        raise PromptError(
            f"cannot interpret {clean!r}: name a light colour ('yellow light'), a mat colour ('purple mat'), "
            f"an object to add ({', '.join(n.replace('_', ' ') for n in manifest() if n != 'person')}), "
            f"a person, or a table height/zoom")
    raw = {"name": name or default_name, "category": category, "params": params,
           "prompts": {cam: clean for cam in cameras}, "instruction": clean[:200]}
    factor = make_factor(raw, list(cameras))
    detail = ", ".join(f"{k}={v}" for k, v in params.items())
    return factor, f"understood: {category}" + (f", {detail}" if detail else "")


def parse_prompt(text: str, cameras: Sequence[str] = ("overhead", "wrist")) -> Factor:
    """Typed prompt -> Factor, or PromptError with a one-line explanation."""
    return interpret_prompt(text, cameras)[0]
