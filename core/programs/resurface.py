"""``resurface``: a new colour or pattern on a surface: the mat, the table around it, or the floor.

The mat is found by colour (``editors/mat.py``). The table is the region of near-uniform colour
that surrounds the mat's outline (grown outwards from a ring around it while the colour stays
within ``TABLE_TOLERANCE`` of the ring's median); the floor is the largest remaining region of
near-uniform colour outside both. Each keeps its shading: the new colour is multiplied by each
pixel's brightness relative to the surface's median (so shadows and the anti-aliased rims stay).

Patterns: ``solid`` (the paper's mat colours, pixel for pixel the edit of earlier releases),
``checker``, ``stripes`` and ``noise`` in two ``colors``, laid out in the surface's image
bounding box with a period of ``scale`` x its width, and ``image`` (a texture file, tiled).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..editors.colors import chroma, hue_distance, parse_color, rgb_to_hsv
from ..editors.mat import EditError, Mat, keypoint_box
from ..lazymodule import lazy
from ..masks import dilate
from .base import Check, EditContext, JudgeContext, Op, ProgramError, choice, color_or_none, fmt, number
from .relight import mae, u8

ndimage = lazy("scipy.ndimage")  # only the calls that need it import it (core/lazymodule.py)

SURFACES = ("mat", "table", "floor")
PATTERNS = ("solid", "checker", "stripes", "noise", "image")
TABLE_TOLERANCE = 38.0  # RGB distance to the ring's median colour that still counts as the table
# The robot's own gripper in a wrist image: it is mounted below the wrist camera, so it fills the same
# pixels in every wrist view, and its grey is the floor's (108 vs 113-118 in the cell's renders). The
# box (x0, y0, x1, y1, fractions of the image) holds its fingers and base as the cell's wrist camera
# sees them (measured on the sample's 96 px wrist renders: columns 0.27-0.75, rows 0.5 down).
WRIST_ROBOT_BOX = (0.25, 0.47, 0.78, 1.0)


def robot_mask(shape: tuple[int, ...], camera: str) -> np.ndarray:
    """(H, W) bool: the pixels the robot itself covers in ``camera``'s image (the wrist camera's
    gripper, ``WRIST_ROBOT_BOX``); none elsewhere."""
    h, w = shape[:2]
    out = np.zeros((h, w), bool)
    if camera == "wrist":
        x0, y0, x1, y1 = WRIST_ROBOT_BOX
        out[int(y0 * h):int(np.ceil(y1 * h)), int(x0 * w):int(np.ceil(x1 * w))] = True
    return out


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
    return u8(out), {"strength": round(float(strength), 4), "color": [int(v) for v in np.clip(target, 0, 255)],
                     "mat_pixels": int(surf.sum())}


def find_table(image: np.ndarray, mat: Mat) -> np.ndarray:
    """(H, W) bool: the table top around the mat (see the module docstring)."""
    ring = dilate(mat.extent, 3) & ~dilate(mat.extent)
    if ring.sum() < 4:
        raise EditError("table not found: no pixels around the mat")
    f = image.astype(np.float32)
    ref = np.median(f[ring], axis=0)
    near = (np.linalg.norm(f - ref, axis=-1) < TABLE_TOLERANCE) & ~mat.extent
    labels, _ = ndimage.label(near)
    touching = np.unique(labels[ring & near])
    table = np.isin(labels, touching[touching > 0])
    if table.mean() < 0.01:
        raise EditError("table not found: the region around the mat is not of one colour")
    return table


def find_floor(image: np.ndarray, taken: np.ndarray) -> np.ndarray:
    """(H, W) bool: the largest near-uniform region outside ``taken`` (mat and table)."""
    f = image.astype(np.float32)
    free = ~dilate(taken)
    if free.sum() < 0.02 * free.size:
        raise EditError("floor not found: the mat and table fill the image")
    ref = np.median(f[free], axis=0)
    near = (np.linalg.norm(f - ref, axis=-1) < TABLE_TOLERANCE) & free
    labels, count = ndimage.label(near)
    if not count:
        raise EditError("floor not found: no uniform region outside the table")
    sizes = np.bincount(labels.ravel())[1:]
    floor = labels == (int(np.argmax(sizes)) + 1)
    if floor.mean() < 0.02:
        raise EditError("floor not found: no uniform region of 2% of the image outside the table")
    return floor


def pattern_field(mask: np.ndarray, pattern: str, scale: float, rng: np.random.Generator,
                  texture: np.ndarray | None = None) -> np.ndarray:
    """(H, W) float in [0, 1]: which of the two colours each pixel takes (1 = the second)."""
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    x0, y0 = xs.min(), ys.min()
    width = max(4.0, float(xs.max() - xs.min() + 1))
    period = max(2.0, scale * width)  # pixels
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    phase = rng.uniform(0, period, 2)
    u, v = (xx - x0 + phase[0]) / period, (yy - y0 + phase[1]) / period
    if pattern == "checker":
        return ((np.floor(2 * u) + np.floor(2 * v)) % 2).astype(np.float32)
    if pattern == "stripes":
        return (np.floor(2 * u) % 2).astype(np.float32)
    if pattern == "noise":
        cells = rng.random((int(h / period * 2) + 3, int(w / period * 2) + 3)).astype(np.float32)
        zoom = ndimage.zoom(cells, period / 2, order=1)[:h, :w]
        out = np.zeros((h, w), np.float32)
        out[: zoom.shape[0], : zoom.shape[1]] = zoom
        return (out > 0.5).astype(np.float32)
    tex = texture if texture is not None else np.zeros((8, 8), np.float32)
    ti = (np.floor(v * tex.shape[0]).astype(int) % tex.shape[0], np.floor(u * tex.shape[1]).astype(int) % tex.shape[1])
    return tex[ti]


@dataclass(frozen=True)
class Resurface(Op):
    """A surface's new look. ``surface``: mat | table | floor; ``color`` (solid) or ``colors``
    (two, for a pattern); ``pattern``: solid | checker | stripes | noise | image (``texture`` = a
    PNG path); ``scale``: the pattern's period as a fraction of the surface's image width."""

    name = "resurface"
    kind = "background"

    surface: str = "mat"
    color: Any = None
    pattern: str = "solid"
    colors: tuple = ()
    scale: float = 0.17
    texture: str | None = None

    def validate(self) -> None:
        choice(self.surface, self.where("surface"), SURFACES)
        choice(self.pattern, self.where("pattern"), PATTERNS)
        object.__setattr__(self, "color", color_or_none(self.color, self.where("color")))
        cols = tuple(color_or_none(c, self.where("colors")) for c in self.colors)
        object.__setattr__(self, "colors", cols)
        number(self.scale, self.where("scale"), 0.02, 2.0)
        if self.pattern == "solid":
            if self.color is None:
                raise ProgramError(f"{self.where('color')}: a solid {self.surface} needs a colour")
        elif self.pattern == "image":
            if not self.texture:
                raise ProgramError(f"{self.where('texture')}: pattern 'image' needs a texture PNG path")
        elif len(cols) != 2:
            if self.color is not None and not cols:  # one colour given: the pattern in it and white
                object.__setattr__(self, "colors", (self.color, "white"))
            else:
                raise ProgramError(f"{self.where('colors')}: a {self.pattern} pattern needs two colours, got {list(cols)}")

    @property
    def legacy(self) -> bool:
        return self.surface == "mat" and self.pattern == "solid"

    def mask(self, ctx_image: np.ndarray, mat: Mat, camera: str = "overhead") -> np.ndarray:
        if self.surface == "mat":
            return mat.surface
        table = find_table(ctx_image, mat)
        if self.surface == "table":
            return table
        # the floor, never the robot's gripper (a wrist view's grey gripper is the floor's grey)
        return find_floor(ctx_image, table | mat.extent | robot_mask(ctx_image.shape, camera))

    def apply(self, ctx: EditContext, rng: np.random.Generator) -> dict[str, Any]:
        mat = ctx.mat()
        strength = rng.uniform(*ctx.settings.mat_strength)
        if self.legacy:
            ctx.image, params = recolor_mat(ctx.image, mat, parse_color(self.color), strength, rng)
            return params
        base = ctx.scene.image if not ctx.warps else ctx.image  # find the table in unedited pixels
        surf = self.mask(base, mat, ctx.camera) & ~ctx.taken()
        if surf.sum() < 4:
            raise EditError(f"no visible {self.surface} to resurface in the {ctx.camera} image")
        img = ctx.image
        f = img.astype(np.float32)
        val = img.max(-1).astype(np.float32) / 255.0
        shade = np.clip(val / max(float(np.median(val[surf])), 1e-3), 0.3, 1.6)[..., None]
        jitter = rng.uniform(0.9, 1.08)
        if self.pattern == "solid":
            new = np.asarray(parse_color(self.color), np.float32) * jitter * shade
            params: dict[str, Any] = {"color": list(parse_color(self.color))}
        else:
            texture = _load_texture(self.texture) if self.pattern == "image" else None
            fld = pattern_field(surf, self.pattern, self.scale * rng.uniform(0.9, 1.1), rng, texture)[..., None]
            if self.pattern == "image":  # a grey texture, shaded like the surface
                new = fld * 255.0 * shade
            else:
                c0, c1 = (np.asarray(parse_color(c), np.float32) for c in self.colors)
                new = (c0 * (1 - fld) + c1 * fld) * jitter * shade
            params = {"pattern": self.pattern, "colors": [list(parse_color(c)) for c in self.colors] if self.colors else None}
        new = np.clip(new, 0, 255)
        out = f.copy()
        out[surf] = f[surf] * (1 - strength) + new[surf] * strength
        ctx.image = u8(out)
        params.update(surface=self.surface, strength=round(float(strength), 4), pixels=int(surf.sum()))
        return params

    # -- the critic's checks ------------------------------------------------------------------
    def region(self, jc: JudgeContext) -> np.ndarray | None:
        if jc.mat is None:
            return None
        if self.surface == "mat":
            return jc.cache.get("aligned_mat_region", jc.mat.surface)
        try:
            return self.mask(jc.original, jc.mat, jc.camera)
        except EditError:
            return None

    def explained(self, jc: JudgeContext, region: np.ndarray) -> np.ndarray:
        """(H, W) bool: the pixels of ``region`` whose candidate colour is this op's new colour (one of
        a pattern's two), after the surface's shading: what the recolour explains. An object added on
        the surface is not (its own colour), so the other ops still see it."""
        if self.pattern == "image":
            return region
        o, c = jc.original, jc.candidate
        val = o.max(-1).astype(np.float32) / 255.0
        shade = np.clip(val / max(float(np.median(val[region])), 1e-3), 0.3, 1.6)[..., None]
        cols = [self.color] if self.pattern == "solid" else list(self.colors)
        px = c.astype(np.float32)
        dist = np.min([np.linalg.norm(px - np.asarray(parse_color(col), np.float32) * shade, axis=-1)
                       for col in cols], axis=0) / 255.0
        return region & (dist < 0.25)

    def checks(self, jc: JudgeContext) -> list[Check]:
        lim = jc.limits
        region = self.region(jc)
        if region is None or region.sum() < 20:
            return [Check(f"visible {self.surface} pixels", 0.0 if region is None else float(region.sum()), 20, True, "change")]
        added = jc.cache.get("added_mask")
        if added is not None:
            region = region & ~added
        o, c = jc.original, jc.candidate
        if self.pattern == "solid":
            checks = color_checks(o, c, region, self.color, f"{self.surface} colour", lim)
        else:
            checks = self._pattern_checks(o, c, region, lim)
        if jc.aligned or any(op.global_for(jc.camera) for op in jc.others(self)):
            return checks  # preservation is the geometric match's (or no pixel is untouched)
        mat = jc.mat
        grown = dilate(region)
        outside = ~dilate(mat.extent | region)
        touched = jc.cache.get("touched_by_others")
        if touched is not None:
            outside &= ~touched
        checks.append(Check(f"outside-{self.surface} MAE", mae(o[outside], c[outside]), lim.max_keep_mae, False, "keep"))
        objects = mat.extent & ~dilate(mat.surface)
        if objects.any() and self.surface == "mat":
            checks.append(Check("objects-on-mat MAE", mae(o[objects], c[objects]), 1.5 * lim.max_keep_mae, False, "keep"))
        if jc.keypoint is not None:
            x0, y0, x1, y1 = keypoint_box(o.shape, jc.keypoint)
            keep = ~grown[y0:y1, x0:x1]
            if added is not None:
                keep &= ~added[y0:y1, x0:x1]
            if keep.any():
                checks.append(Check(f"keypoint-patch (off-{self.surface} pixels) MAE",
                                    mae(o[y0:y1, x0:x1][keep], c[y0:y1, x0:x1][keep]),
                                    1.5 * lim.max_keep_mae, False, "keep"))
        return checks

    def _pattern_checks(self, o, c, region, lim) -> list[Check]:
        """The two pattern colours cover the surface (each pixel near one of them, after shading)."""
        val = o.max(-1).astype(np.float32) / 255.0
        shade = np.clip(val / max(float(np.median(val[region])), 1e-3), 0.3, 1.6)[region][:, None]
        if self.pattern == "image":
            lo, lc = o[region].astype(np.float32).mean(-1), c[region].astype(np.float32).mean(-1)
            ratio = float(lc.std() / max(lo.std(), 4.0))
            return [Check("texture contrast ratio on the surface", ratio, 1.5, True, "change")]
        cols = [np.asarray(parse_color(x), np.float32) for x in self.colors]
        px = c[region].astype(np.float32)  # (N, 3)
        dist = np.min([np.linalg.norm(px - col * shade, axis=1) for col in cols], axis=0) / 255.0
        near = float((dist < 0.22).mean())
        both = [float((np.linalg.norm(px - col * shade, axis=1) / 255.0 < 0.22).mean()) for col in cols]
        return [Check(f"{self.surface} covered by the {self.pattern} colours (fraction)", near, 0.6, True, "change"),
                Check(f"{self.surface} share of the rarer {self.pattern} colour", min(both), 0.1, True, "change")]

    def describe(self) -> str:
        what = [self.surface]
        if self.pattern == "solid":
            what.append(str(self.color))
        else:
            what.append(self.pattern)
            what += [str(c) for c in self.colors]
            if self.scale != 0.17:
                what.append(f"scale {fmt(self.scale)}")
        return f"resurface({', '.join(what)})"

    def prompt(self, camera: str) -> str:
        where = "the pink mat that objects are on" if self.surface == "mat" else f"the {self.surface}"
        if self.pattern == "solid":
            look = str(self.color)
        else:
            look = f"a {' and '.join(str(c) for c in self.colors)} {self.pattern} pattern"
        return (f"Change the colour of {where} to {look}. Preserve the different objects on the mat, the lighting "
                f"and the overall composition.")


def color_checks(o: np.ndarray, c: np.ndarray, region: np.ndarray, color: Any, what: str, lim) -> list[Check]:
    """The region moved toward ``color`` in chromaticity over most of its pixels."""
    target = np.array(parse_color(color), np.float32)
    ct, co, cc = chroma(target), chroma(o[region]), chroma(c[region])  # (3,), (N, 3), (N, 3)
    d0 = float(np.linalg.norm(co.mean(0) - ct))
    d1 = float(np.linalg.norm(cc.mean(0) - ct))
    progress = 1.0 - d1 / max(d0, 1e-6)
    closer = float((np.linalg.norm(cc - ct, axis=1) < np.linalg.norm(cc - co, axis=1)).mean())
    hue_shift = float(hue_distance(rgb_to_hsv(o[region].mean(0))[0], rgb_to_hsv(c[region].mean(0))[0]))
    label = "mat" if what == "mat colour" else what.split()[0]
    return [Check(f"{label} colour progress toward {color} (hue shift {hue_shift:.0f} deg)", progress,
                  lim.min_color_progress, True, "change"),
            Check(f"{label} fraction recoloured", closer, lim.min_recolored, True, "change")]


def _load_texture(path: str) -> np.ndarray:
    from PIL import Image
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L"), np.float32) / 255.0
    except OSError as exc:
        raise EditError(f"texture {path!r} cannot be read: {exc}") from None
