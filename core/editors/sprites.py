"""The bundled sprite set (``core/data/sprites``, drawn by its ``make_sprites.py``): load, tint, scale.

Grey pixels of a sprite (saturation < ``TINT_MAX_SAT``) are its tintable body and take the
requested colour, keeping their shading; coloured pixels (a flame, a face, leaves) stay as drawn.
"""
from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import numpy as np
from PIL import Image

from ..png import decode_image
from .colors import rgb_to_hsv

TINT_MAX_SAT = 0.12


@lru_cache(maxsize=1)
def manifest() -> dict[str, dict]:
    """name -> {"file", "default_color", "size" ("large"|"small"), "words", "source"}."""
    text = resources.files("roboart.core").joinpath("data/sprites/sprites.json").read_text()
    return json.loads(text)


@lru_cache(maxsize=1)
def sprites_hash() -> str:
    """Hash of sprites.json and every sprite PNG (enters the editor's config, hence the cache key)."""
    import hashlib
    h = hashlib.sha256()
    root = resources.files("roboart.core").joinpath("data/sprites")
    h.update(root.joinpath("sprites.json").read_bytes())
    for name in sorted(manifest()):
        h.update(root.joinpath(manifest()[name]["file"]).read_bytes())
    return h.hexdigest()[:16]


@lru_cache(maxsize=None)
def _load(name: str) -> np.ndarray:
    entry = manifest()[name]
    with resources.files("roboart.core").joinpath(f"data/sprites/{entry['file']}").open("rb") as f:
        return decode_image(f, mode="RGBA")  # (64, 64, 4)


def sprite_for(target_object: str | None, category: str) -> str:
    """The sprite that best names ``target_object`` ("scented candle" -> candle); person for people."""
    if category == "person":
        return "person"
    text = (target_object or "").lower()
    best, best_len = None, 0
    for name, entry in manifest().items():
        for word in entry["words"] + [name.replace("_", " ")]:
            if word in text and len(word) > best_len:
                best, best_len = name, len(word)
    return best or "box"  # an unknown object: a neutral box of the requested colour


def render(name: str, height: int, color: tuple[int, int, int], aspect_jitter: float = 1.0) -> np.ndarray:
    """(h, w, 4) float32 RGBA in [0, 1]: the sprite tinted with ``color``, ``height`` px tall."""
    rgba = _load(name).astype(np.float32) / 255.0
    sat = rgb_to_hsv(rgba[..., :3] * 255.0)[..., 1]
    g = rgba[..., :3].mean(-1, keepdims=True)  # (64, 64, 1) shading level of the grey body
    tint = np.asarray(color, dtype=np.float32)[None, None, :] / 255.0
    tinted = np.clip(tint * (0.4 + 0.8 * g) + (g - 0.75) * 0.15, 0.0, 1.0)
    rgb = np.where((sat < TINT_MAX_SAT)[..., None], tinted, rgba[..., :3])
    out = np.concatenate([rgb, rgba[..., 3:]], axis=-1)
    # crop the transparent margin so that "height" is the object's height, not the canvas's
    ys, xs = np.nonzero(out[..., 3] > 0.05)
    out = out[ys.min(): ys.max() + 1, xs.min(): xs.max() + 1]
    h = max(3, int(round(height)))
    w = max(3, int(round(h * out.shape[1] / out.shape[0] * aspect_jitter)))
    im = Image.fromarray((out * 255).astype(np.uint8), mode="RGBA").resize((w, h), Image.BILINEAR)
    return np.asarray(im, dtype=np.float32) / 255.0


def sprite_aspect(name: str) -> float:
    """Width / height of the sprite's visible part."""
    alpha = _load(name)[..., 3] > 12
    ys, xs = np.nonzero(alpha)
    return float(xs.max() - xs.min() + 1) / float(ys.max() - ys.min() + 1)
