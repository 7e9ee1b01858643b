"""The offline default editor: every factor category from its params, no weights, no simulator.

It sees only the nominal image, the factor (category + params) and the bundled sprites, so a new
factor of a known category (yellow light, a purple mat, a red cup) needs no code. Per category
(paper appendix A's prompts):

* ``lighting``: colourise with an intense ``target_color`` light: the bottom half of the overhead
  image (feathered seam), the whole wrist image. Luminance is kept, the colour replaced.
* ``background``: recolour the pink mat (found by colour, ``mat.py``) to ``target_color``, keeping
  its shading (per-pixel value relative to the mat's median) and everything standing on it.
* ``distractor``/``person``: composite a tinted sprite (``target_object``, ``target_color``,
  ``size`` large|small) at the mat's edge (``small``: on the mat; a person: at the far edge,
  "behind the platform"), never over the target keypoint's patch and with the least overlap
  with the objects on the mat.
* ``geometry`` (table height): recolour the mat to ``target_color``, then zoom by ``zoom`` on the
  table (crop around the mat's centre, resized back).

Candidate ``i`` of seed ``s`` draws its strength and placement from ``default_rng([s, i])``: the
same (seed, i) always gives the same image, different seeds different ones.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from PIL import Image

from ..factors import Factor, FactorError
from .base import Candidate, Editor
from .colors import luminance, parse_color
from .mat import EditError, Mat, MatNotFoundError, find_mat, keypoint_box, keypoint_for, object_boxes
from .prompt_parser import PromptError, interpret_prompt, parse_prompt
from .sprites import manifest, render, sprite_aspect, sprite_for, sprites_hash

__all__ = ["ProceduralEditor", "interpret_prompt", "parse_prompt", "PromptError", "EditError",
           "MatNotFoundError"]

VERSION = 1  # bump when an edit's pixels change for the same inputs (enters config(), the cache key)


class ProceduralEditor(Editor):
    """Offline edits by category. Ranges are (low, high) drawn uniformly per candidate."""

    name = "procedural"

    def __init__(self, light_strength: tuple[float, float] = (0.6, 0.85),
                 mat_strength: tuple[float, float] = (0.85, 1.0),
                 large_size: tuple[float, float] = (0.28, 0.36),
                 person_size: tuple[float, float] = (0.45, 0.6),
                 zoom_jitter: float = 0.15) -> None:
        # light_strength: blend weight of the coloured light; appendix A asks for "extremely intense"
        self.light_strength = tuple(float(v) for v in light_strength)
        # mat_strength: blend weight of the new mat colour (1 = fully replaced)
        self.mat_strength = tuple(float(v) for v in mat_strength)
        # large_size / person_size: sprite height as a fraction of min(H, W) / of H ("larger than any
        # object at the edge of the mat")
        self.large_size = tuple(float(v) for v in large_size)
        self.person_size = tuple(float(v) for v in person_size)
        # zoom_jitter: candidates use 1 + (zoom - 1) * U(1 - j, 1 + j)
        self.zoom_jitter = float(zoom_jitter)
        for field in ("light_strength", "mat_strength", "large_size", "person_size"):
            lo, hi = getattr(self, field)
            if not 0 < lo <= hi <= 1:
                raise FactorError(f"ProceduralEditor: field {field!r} must satisfy 0 < low <= high <= 1, got {(lo, hi)}")

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "version": VERSION, "light_strength": list(self.light_strength),
                "mat_strength": list(self.mat_strength), "large_size": list(self.large_size),
                "person_size": list(self.person_size), "zoom_jitter": self.zoom_jitter,
                "sprites": sprites_hash()}

    # -- entry points ---------------------------------------------------------------------------

    def edit(self, image: np.ndarray, factor: Factor, camera: str, n: int, seed: int,
             instruction: Any | None = None) -> list[Candidate]:
        img = _check(image)
        keypoint = keypoint_for(instruction, camera)
        scene = _Scene(img, camera)  # the mat is found once for all candidates
        out = []
        for i in range(int(n)):
            rng = np.random.default_rng([int(seed) % 2 ** 63, i])  # any int seed, negative ones too
            edited, params = self._one(scene, factor, camera, rng, keypoint)
            params.update(category=factor.category, seed=int(seed), index=i)
            out.append(Candidate(edited, params))
        return out

    def edit_prompt(self, image: np.ndarray, text: str, camera: str, n: int = 4, seed: int = 0,
                    instruction: Any | None = None) -> tuple[list[Candidate], Factor, str]:
        """Edit with a typed prompt: (candidates, the inferred factor, "understood: ..." line)."""
        factor, understood = interpret_prompt(text, cameras=(camera,))
        return self.edit(image, factor, camera, n, seed, instruction), factor, understood

    # -- categories -----------------------------------------------------------------------------

    def _one(self, scene, factor, camera, rng, keypoint):
        img = scene.image
        cat, p = factor.category, factor.params
        where = f"factor {factor.name!r}: params.target_color"
        if cat == "lighting":
            return lighting(img, _color(p, "red", where), camera, rng.uniform(*self.light_strength), rng)
        if cat == "background":
            mat = scene.mat()
            return recolor_mat(img, mat, _color(p, "blue", where), rng.uniform(*self.mat_strength), rng)
        if cat in ("distractor", "person"):
            return self._add_object(scene, factor, camera, rng, keypoint)
        if cat == "geometry":
            mat = scene.mat()
            recolored, params = recolor_mat(img, mat, _color(p, "pale grey", where),
                                            rng.uniform(*self.mat_strength), rng)
            try:
                zoom = float(p.get("zoom", 1.15))
            except (TypeError, ValueError):
                raise FactorError(f"factor {factor.name!r}: params.zoom must be a number, got {p.get('zoom')!r}") from None
            if not 1.0 <= zoom <= 3.0:
                raise FactorError(f"factor {factor.name!r}: params.zoom must be in [1, 3], got {zoom}")
            z = 1.0 + (zoom - 1.0) * rng.uniform(1 - self.zoom_jitter, 1 + self.zoom_jitter)
            zoomed, zparams = zoom_on(recolored, mat.centroid, z, keypoint)
            return zoomed, {**params, **zparams}
        raise FactorError(f"factor {factor.name!r}: the procedural editor has no edit for category {cat!r}")

    def _add_object(self, scene, factor, camera, rng, keypoint):
        img = scene.image
        p = factor.params
        sprite = sprite_for(p.get("target_object"), factor.category)
        entry = manifest()[sprite]
        size = "large" if factor.category == "person" else str(p.get("size") or entry["size"]).lower()
        if size not in ("large", "small"):
            raise FactorError(f"factor {factor.name!r}: params.size must be 'large' or 'small', got {size!r}")
        color = _color(p, entry["default_color"], f"factor {factor.name!r}: params.target_color")
        try:
            mat = scene.mat()
        except MatNotFoundError:
            mat = None  # e.g. a wrist view past the mat: place along the image's bottom edge
        h, w = img.shape[:2]
        base = min(h, w)
        if factor.category == "person":
            height = rng.uniform(*self.person_size) * h
        elif size == "large":
            height = rng.uniform(*self.large_size) * base
        else:
            boxes = object_boxes(mat) if mat is not None else []
            typical = np.median([y1 - y0 for _, y0, _, y1 in boxes]) if boxes else 0.12 * base
            # about the area of a typical object on the mat: a narrow sprite (a candle) stands taller
            aspect = sprite_aspect(sprite)
            height = float(np.clip(typical * rng.uniform(0.95, 1.25) / np.sqrt(aspect), 0.08 * base, 0.22 * base))
        rgba = render(sprite, height, color, aspect_jitter=rng.uniform(0.9, 1.1))
        x0, y0, placement = place(rgba, img.shape, mat, keypoint, factor.category, size, rng)
        out = composite(img, rgba, x0, y0)
        sh, sw = rgba.shape[:2]
        return out, {"sprite": sprite, "color": list(color), "size": size, "box": [x0, y0, x0 + sw, y0 + sh],
                     "placement": placement}


class _Scene:
    """The input image and, computed on first use, its mat (or the MatNotFoundError to re-raise)."""

    def __init__(self, image: np.ndarray, camera: str) -> None:
        self.image, self.camera = image, camera
        self._mat: Mat | MatNotFoundError | None = None

    def mat(self) -> Mat:
        if self._mat is None:
            try:
                self._mat = find_mat(self.image, self.camera)
            except MatNotFoundError as exc:
                self._mat = exc
        if isinstance(self._mat, MatNotFoundError):
            raise self._mat
        return self._mat


# -- the edits, as plain functions (the critic's tests and the benchmark call them too) ----------

def lighting(img: np.ndarray, color: tuple[int, int, int], camera: str, strength: float,
             rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Colourise with light of ``color``: overhead -> bottom half (seam at 45-55% of H), else all."""
    h, w = img.shape[:2]
    f = img.astype(np.float32)
    lum = luminance(f)[..., None] / 255.0  # (H, W, 1)
    c = np.asarray(color, dtype=np.float32)
    c = c / max(c.max(), 1.0)  # brightest channel -> 1: a light of that hue
    gain = rng.uniform(1.3, 2.0)  # "extremely intense": brighter than the scene
    tone = lum * gain / (1.0 + (gain - 1.0) * lum)  # brightens, never clips: dark < light stays so
    lit = 255.0 * c * (0.12 + 0.88 * tone)  # (H, W, 3) the scene's luminance in the light's colour
    if camera == "overhead":
        seam = rng.uniform(0.45, 0.55) * h
        feather = max(1.0, 0.06 * h)
        ys = np.arange(h, dtype=np.float32)[:, None, None]
        weight = np.clip((ys - seam) / feather + 0.5, 0.0, 1.0) * strength  # (H, 1, 1)
        region = "bottom half"
    else:
        seam, weight, region = 0.0, np.float32(strength), "whole image"
    out = f * (1 - weight) + lit * weight
    return _u8(out), {"strength": round(float(strength), 4), "gain": round(float(gain), 4),
                      "region": region, "seam_y": round(float(seam), 2), "color": list(color)}


def recolor_mat(img: np.ndarray, mat: Mat, color: tuple[int, int, int], strength: float,
                rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """Recolour the visible mat to ``color`` (brightness-jittered per candidate), keeping its shading."""
    f = img.astype(np.float32)
    val = img.max(-1).astype(np.float32) / 255.0  # HSV value
    surf = mat.surface
    shade = val / max(float(np.median(val[surf])), 1e-3)  # (H, W) 1 at the mat's typical brightness
    shade = np.clip(shade, 0.3, 1.6)[..., None]
    target = np.asarray(color, dtype=np.float32) * rng.uniform(0.9, 1.08) + rng.uniform(-6, 6, 3)
    new = np.clip(target * shade, 0, 255)
    out = f.copy()
    out[surf] = f[surf] * (1 - strength) + new[surf] * strength
    return _u8(out), {"strength": round(float(strength), 4), "color": [int(v) for v in np.clip(target, 0, 255)],
                      "mat_pixels": int(surf.sum())}


def zoom_on(img: np.ndarray, center: tuple[float, float], zoom: float,
            keypoint: tuple[float, float] | None = None) -> tuple[np.ndarray, dict]:
    """Crop a (W/zoom, H/zoom) window around ``center`` (kept inside the image) and resize back."""
    h, w = img.shape[:2]
    cw, ch = w / zoom, h / zoom
    x0 = float(np.clip(center[0] - cw / 2, 0, w - cw))
    y0 = float(np.clip(center[1] - ch / 2, 0, h - ch))
    im = Image.fromarray(img).resize((w, h), Image.BILINEAR, box=(x0, y0, x0 + cw, y0 + ch))
    params = {"zoom": round(float(zoom), 4), "crop": [round(x0, 2), round(y0, 2), round(x0 + cw, 2), round(y0 + ch, 2)]}
    if keypoint is not None:
        params["keypoint_after"] = [round((keypoint[0] - x0) * zoom, 2), round((keypoint[1] - y0) * zoom, 2)]
    return np.asarray(im, dtype=np.uint8).copy(), params


def place(rgba: np.ndarray, shape: tuple[int, ...], mat: Mat | None, keypoint, category: str, size: str,
          rng: np.random.Generator, tries: int = 160) -> tuple[int, int, str]:
    """Top-left corner for the sprite: anchor points at the mat's edge (small: on the mat; person: its
    far half), never over the keypoint's patch, least overlap with the objects on the mat."""
    h, w = shape[:2]
    sh, sw = rgba.shape[:2]
    alpha = rgba[..., 3] > 0.3
    visible = float(alpha.sum())
    if mat is not None and size == "small" and category != "person":
        anchors, where = np.argwhere(mat.surface), "on the mat"
    elif mat is not None:
        anchors, where = np.argwhere(mat.boundary), "mat edge"
        if category == "person":  # behind the table: the boundary's far (upper) half
            far = anchors[anchors[:, 0] <= mat.bbox[1] + 0.5 * (mat.bbox[3] - mat.bbox[1])]
            anchors = far if len(far) else anchors
    else:
        anchors = np.array([[h - 1, x] for x in range(w)])
        where = "image bottom edge (mat not found)"
    kbox = keypoint_box(shape, keypoint, margin=2) if keypoint is not None else None  # 2 px clearance
    objects = mat.objects if mat is not None else np.zeros((h, w), bool)
    picks = anchors[rng.choice(len(anchors), size=min(tries, len(anchors)), replace=False)]
    best, best_cost = None, np.inf
    for ay, ax in picks:
        if category == "person":
            x0, y0 = int(ax - sw // 2), int(ay - sh + sh // 4)  # standing behind the edge
        else:
            x0, y0 = int(ax - sw // 2), int(ay - sh // 2)
        x0 = min(max(x0, -(sw // 3)), w - 2 * sw // 3)  # at most a third off the image
        y0 = min(max(y0, -(sh // 3)), h - 2 * sh // 3)
        ys0, xs0 = max(0, y0), max(0, x0)
        ys1, xs1 = min(h, y0 + sh), min(w, x0 + sw)
        win = alpha[ys0 - y0: ys1 - y0, xs0 - x0: xs1 - x0]  # the visible part of the sprite
        if kbox is not None:
            kx0, ky0 = max(kbox[0], xs0), max(kbox[1], ys0)
            kx1, ky1 = min(kbox[2], xs1), min(kbox[3], ys1)
            if kx1 > kx0 and ky1 > ky0 and win[ky0 - ys0: ky1 - ys0, kx0 - xs0: kx1 - xs0].any():
                continue  # never hide what the policy must see
        overlap = int((win & objects[ys0:ys1, xs0:xs1]).sum())
        cost = overlap + 0.02 * float(visible - win.sum())  # overlap with objects, then off-image
        if cost < best_cost:
            best, best_cost = (x0, y0), cost
            if overlap == 0 and rng.random() < 0.5:
                break  # a free spot: take it (seeded) so that candidates spread out
    if best is None:
        raise EditError(f"no place for a {sw}x{sh} sprite at the {where} that leaves the target keypoint visible")
    return int(best[0]), int(best[1]), where


def composite(img: np.ndarray, rgba: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """Alpha-blend ``rgba`` (h, w, 4 float in [0, 1]) onto ``img`` with its top-left at (x0, y0)."""
    h, w = img.shape[:2]
    sh, sw = rgba.shape[:2]
    out = img.astype(np.float32)
    ys0, xs0, ys1, xs1 = max(0, y0), max(0, x0), min(h, y0 + sh), min(w, x0 + sw)
    if ys1 <= ys0 or xs1 <= xs0:
        return img.copy()
    part = rgba[ys0 - y0: ys1 - y0, xs0 - x0: xs1 - x0]
    a = part[..., 3:]
    out[ys0:ys1, xs0:xs1] = out[ys0:ys1, xs0:xs1] * (1 - a) + part[..., :3] * 255.0 * a
    return _u8(out)


def _color(params: dict, default: str, where: str) -> tuple[int, int, int]:
    return parse_color(params.get("target_color", default), where)


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _check(image: Any) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        shape = getattr(image, "shape", None)
        raise EditError(f"the procedural editor needs an (H, W, 3) uint8 image, got {type(image).__name__} {shape}")
    return image

