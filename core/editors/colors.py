"""Colour names and colour-space helpers shared by the procedural editor and the heuristic critic.

Factor params name colours in words (``target_color = "pale grey"``); :func:`parse_color` turns a
name (with an optional ``light``/``pale``/``pastel`` (paler), ``dark``/``deep`` (darker) or
``bright``/``vivid`` (the colour itself) modifier) or ``#rrggbb``
into an RGB triple. ``rgb_to_hsv`` works on whole images in numpy: hue in degrees [0, 360),
saturation and value in [0, 1].
"""
from __future__ import annotations

import re

import numpy as np

from ..factors import FactorError
from ..schema import MAX_NAME, short
from ..validate import is_number

# Plain sRGB values chosen to read clearly at 96x96 (not a colour standard).
COLORS: dict[str, tuple[int, int, int]] = {
    "red": (220, 30, 30), "green": (30, 180, 40), "blue": (30, 70, 220), "yellow": (240, 220, 30),
    "orange": (245, 140, 20), "purple": (130, 40, 170), "violet": (140, 80, 220),
    "magenta": (220, 30, 200), "pink": (240, 140, 190), "cyan": (30, 210, 220), "teal": (20, 140, 140),
    "turquoise": (50, 210, 190), "brown": (120, 75, 40), "beige": (220, 205, 170), "cream": (245, 235, 200),
    "white": (245, 245, 245), "black": (25, 25, 25), "grey": (128, 128, 128), "gray": (128, 128, 128),
    "silver": (190, 190, 195), "gold": (215, 175, 40), "navy": (20, 30, 110), "lime": (150, 230, 40),
    "olive": (120, 130, 40), "maroon": (120, 20, 30), "indigo": (70, 30, 150), "amber": (250, 180, 20),
    "crimson": (190, 20, 50),
}
# "bright" / "vivid" keep the named colour (a saturated one, not a paler one); a bright *light* is a
# brighter light (the prompt parser reads "a bright red light" as red, intensity 1.4)
MODIFIERS = {"light": 0.45, "pale": 0.55, "pastel": 0.55, "bright": 0.0, "vivid": 0.0, "dark": -0.45, "deep": -0.3}
_HEX = re.compile(r"^#?([0-9a-fA-F]{6})$")


def parse_color(name: object, where: str = "target_color") -> tuple[int, int, int]:
    """``"yellow"``, ``"pale grey"``, ``"#ffcc00"`` or an ``[r, g, b]`` list -> (r, g, b) ints."""
    if isinstance(name, (list, tuple)) and len(name) == 3:
        if not all(is_number(v) for v in name):  # NaN, inf, true or "1" is no channel value
            raise FactorError(f"{where}: an [r, g, b] colour must be three finite numbers, got {short(name)}")
        return tuple(int(np.clip(v, 0, 255)) for v in name)  # type: ignore[return-value]
    if isinstance(name, str) and len(name) > MAX_NAME:
        raise FactorError(f"{where}: a colour name is at most {MAX_NAME} characters, got {len(name)}")
    if not isinstance(name, str) or not name.strip():
        raise FactorError(f"{where}: expected a colour name, got {name!r}")
    text = name.strip().lower()
    m = _HEX.match(text)
    if m:
        h = m.group(1)
        return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)
    words = text.replace("-", " ").split()
    if words and words[-1] in COLORS:
        base = np.array(COLORS[words[-1]], dtype=np.float64)
        for w in words[:-1]:
            amount = MODIFIERS.get(w)
            if amount is None:
                continue  # "scented", "matte", ... carry no colour
            base = base + (255 - base) * amount if amount >= 0 else base * (1 + amount)
        return tuple(int(round(v)) for v in np.clip(base, 0, 255))  # type: ignore[return-value]
    raise FactorError(f"{where}: unknown colour {name!r}; known: {', '.join(sorted(COLORS))} "
                      f"(optionally with light/pale/bright/dark/deep) or #rrggbb")


def rgb_to_hsv(img: np.ndarray) -> np.ndarray:
    """(..., 3) uint8 or float in [0, 255] -> (..., 3) float32: hue degrees, saturation, value."""
    rgb = np.asarray(img, dtype=np.float32) / 255.0
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    mx, mn = rgb.max(-1), rgb.min(-1)
    delta = mx - mn
    safe = np.where(delta > 0, delta, 1.0)
    hue = np.where(mx == r, ((g - b) / safe) % 6.0,
                   np.where(mx == g, (b - r) / safe + 2.0, (r - g) / safe + 4.0)) * 60.0
    hue = np.where(delta > 0, hue, 0.0)
    sat = np.where(mx > 0, delta / np.where(mx > 0, mx, 1.0), 0.0)
    return np.stack([hue, sat, mx], axis=-1).astype(np.float32)


def luminance(img: np.ndarray) -> np.ndarray:
    """(..., 3) -> (...) float32 Rec. 601 luma in [0, 255]."""
    rgb = np.asarray(img, dtype=np.float32)
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


def chroma(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3) normalised chromaticity r/(r+g+b), ...: brightness-free colour."""
    rgb = np.asarray(rgb, dtype=np.float32) + 1.0
    return rgb / rgb.sum(-1, keepdims=True)


def hue_distance(a: np.ndarray | float, b: np.ndarray | float) -> np.ndarray:
    """Angular distance between hues in degrees, in [0, 180]."""
    d = np.abs(np.asarray(a, dtype=np.float32) - np.asarray(b, dtype=np.float32)) % 360.0
    return np.minimum(d, 360.0 - d)
