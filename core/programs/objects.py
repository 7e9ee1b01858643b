"""``add_object`` and ``add_person``: composite tinted sprites (or generated primitive shapes).

A sprite of the bundled set (``target_object`` names it: "scented candle" -> candle; an unknown
name falls back to a neutral box) is tinted, scaled (``size`` large | small: larger than any object
at the mat's edge, or about the size of the objects on the mat) and placed ``count`` times:

* ``auto``: small objects on the mat, large ones at the mat's edge, people behind the table (the
  far half of the mat's outline), as the paper's prompts ask;
* ``mat_edge`` / ``on_mat`` / ``behind`` (the far half of the mat's outline) / ``front`` (the
  near half) / ``left`` / ``right`` (the left or right third of the mat's outline, as the image
  shows it).

Never over the target keypoint's patch, with the least overlap with the objects on the mat and
the objects placed before. A placement that cannot keep the keypoint visible is an EditError.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..editors.colors import parse_color
from ..editors.mat import EditError, Mat, keypoint_box, object_boxes
from ..editors.sprites import manifest, render, sprite_aspect, sprite_for
from ..lazymodule import lazy
from ..masks import dilate, opening
from .base import Check, EditContext, JudgeContext, Op, ProgramError, choice, color_or_none, number
from .relight import mae, u8

ndimage = lazy("scipy.ndimage")  # only the calls that need it import it (core/lazymodule.py)

PLACEMENTS = ("auto", "mat_edge", "on_mat", "behind", "front", "left", "right")
SIZES = ("auto", "large", "small")
SHAPES = ("sprite", "disc", "square", "triangle")


def place(rgba: np.ndarray, shape: tuple[int, ...], mat: Mat | None, keypoint, category: str, size: str,
          rng: np.random.Generator, tries: int = 160, placement: str = "auto",
          taken: np.ndarray | None = None) -> tuple[int, int, str]:
    """Top-left corner for the sprite: anchor points at the mat's edge (small: on the mat; person: its
    far half), never over the keypoint's patch, least overlap with the objects on the mat."""
    h, w = shape[:2]
    sh, sw = rgba.shape[:2]
    alpha = rgba[..., 3] > 0.3
    visible = float(alpha.sum())
    standing = category == "person"
    if placement == "auto":
        placement = "behind" if standing else ("on_mat" if size == "small" else "mat_edge")
    if mat is not None and placement == "on_mat":
        anchors, where = np.argwhere(mat.surface), "on the mat"
    elif mat is not None:
        anchors, where = np.argwhere(mat.boundary), "mat edge"
        x0b, y0b, x1b, y1b = mat.bbox
        if placement == "behind":  # behind the table: the boundary's far (upper) half
            sub = anchors[anchors[:, 0] <= y0b + 0.5 * (y1b - y0b)]
            where = "mat edge, far side" if not standing else where
        elif placement == "front":
            sub, where = anchors[anchors[:, 0] >= y0b + 0.5 * (y1b - y0b)], "mat edge, near side"
        elif placement == "left":
            sub, where = anchors[anchors[:, 1] <= x0b + (x1b - x0b) / 3.0], "mat edge, left"
        elif placement == "right":
            sub, where = anchors[anchors[:, 1] >= x1b - (x1b - x0b) / 3.0], "mat edge, right"
        else:
            sub = anchors
        anchors = sub if len(sub) else anchors
    else:
        anchors = np.array([[h - 1, x] for x in range(w)])
        where = "image bottom edge (mat not found)"
    kbox = keypoint_box(shape, keypoint, margin=2) if keypoint is not None else None  # 2 px clearance
    objects = mat.objects if mat is not None else np.zeros((h, w), bool)
    if taken is not None:
        objects = objects | taken
    picks = anchors[rng.choice(len(anchors), size=min(tries, len(anchors)), replace=False)]
    best, best_cost = None, np.inf
    for ay, ax in picks:
        if standing:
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
    return u8(out)


def footprint(shape: tuple[int, ...], rgba: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """(H, W) bool: the pixels a composited sprite covers."""
    h, w = shape[:2]
    out = np.zeros((h, w), bool)
    sh, sw = rgba.shape[:2]
    ys0, xs0, ys1, xs1 = max(0, y0), max(0, x0), min(h, y0 + sh), min(w, x0 + sw)
    if ys1 > ys0 and xs1 > xs0:
        out[ys0:ys1, xs0:xs1] = rgba[ys0 - y0: ys1 - y0, xs0 - x0: xs1 - x0, 3] > 0.3
    return out


def primitive(shape: str, height: float, color: tuple[int, int, int]) -> np.ndarray:
    """(h, w, 4) float RGBA: a generated shape (disc, square, triangle), shaded top-left to bottom-right."""
    h = max(3, int(round(height)))
    yy, xx = np.mgrid[0:h, 0:h].astype(np.float32) / max(1, h - 1)
    if shape == "disc":
        alpha = ((xx - 0.5) ** 2 + (yy - 0.5) ** 2 <= 0.25).astype(np.float32)
    elif shape == "triangle":
        alpha = (np.abs(xx - 0.5) <= 0.5 * yy).astype(np.float32)
    else:
        alpha = np.ones((h, h), np.float32)
    shade = 1.1 - 0.35 * (xx + yy) / 2.0
    rgb = np.clip(np.asarray(color, np.float32)[None, None, :] / 255.0 * shade[..., None], 0, 1)
    return np.concatenate([rgb, alpha[..., None]], axis=-1)


@dataclass(frozen=True)
class AddObject(Op):
    """``count`` copies of ``target_object`` (a sprite name or word) or a generated ``shape``, in
    ``color`` (default: the sprite's own), ``size`` large | small | auto, at ``placement``."""

    name = "add_object"
    kind = "distractor"

    target_object: str | None = None
    color: Any = None
    size: str = "auto"
    count: int = 1
    placement: str = "auto"
    shape: str = "sprite"

    def validate(self) -> None:
        if self.target_object is not None and not isinstance(self.target_object, str):
            raise ProgramError(f"{self.where('target_object')} must be an object name, got {self.target_object!r}")
        object.__setattr__(self, "color", color_or_none(self.color, self.where("color")))
        choice(str(self.size).lower(), self.where("size"), SIZES)
        object.__setattr__(self, "size", str(self.size).lower())
        if isinstance(self.count, bool) or not isinstance(self.count, int) or not 1 <= self.count <= 8:
            raise ProgramError(f"{self.where('count')} must be an integer in [1, 8], got {self.count!r}")
        choice(self.placement, self.where("placement"), PLACEMENTS)
        choice(self.shape, self.where("shape"), SHAPES)
        if self.shape == "sprite" and not self.target_object and self.name == "add_object":
            raise ProgramError(f"{self.where('target_object')}: name the object to add (or a generated 'shape')")

    @property
    def person(self) -> bool:
        return self.name == "add_person"

    def sprite(self) -> str:
        return sprite_for(self.target_object, "person" if self.person else "distractor")

    def resolved_size(self) -> str:
        if self.person:
            return "large"
        if self.size != "auto":
            return self.size
        return manifest()[self.sprite()]["size"] if self.shape == "sprite" else "small"

    def apply(self, ctx: EditContext, rng: np.random.Generator) -> dict[str, Any]:
        s = ctx.settings
        img = ctx.image
        sprite = self.sprite() if self.shape == "sprite" else self.shape
        entry = manifest().get(sprite, {"default_color": "grey", "size": "small"})
        size = self.resolved_size()
        color = parse_color(self.color if self.color is not None else entry["default_color"], self.where("color"))
        try:
            mat = ctx.mat()
        except EditError:
            mat = None  # e.g. a wrist view past the mat: place along the image's bottom edge
        h, w = img.shape[:2]
        base = min(h, w)
        placed = []
        for _ in range(self.count):
            if self.person:
                height = rng.uniform(*s.person_size) * h
            elif size == "large":
                height = rng.uniform(*s.large_size) * base
            else:
                boxes = object_boxes(mat) if mat is not None else []
                typical = np.median([y1 - y0 for _, y0, _, y1 in boxes]) if boxes else 0.12 * base
                # about the area of a typical object on the mat: a narrow sprite (a candle) stands taller
                aspect = sprite_aspect(sprite) if self.shape == "sprite" else 1.0
                height = float(np.clip(typical * rng.uniform(0.95, 1.25) / np.sqrt(aspect), 0.08 * base, 0.22 * base))
            if self.shape == "sprite":
                rgba = render(sprite, height, color, aspect_jitter=rng.uniform(0.9, 1.1))
            else:
                rgba = primitive(self.shape, height, color)
            x0, y0, where = place(rgba, img.shape, mat, ctx.keypoint, "person" if self.person else "distractor",
                                  size, rng, placement=self.placement, taken=ctx.taken() if ctx.added else None)
            img = composite(img, rgba, x0, y0)
            ctx.added.append(footprint(img.shape, rgba, x0, y0))
            sh, sw = rgba.shape[:2]
            placed.append({"box": [x0, y0, x0 + sw, y0 + sh], "placement": where})
        ctx.image = img
        out: dict[str, Any] = {"sprite": sprite, "color": list(color), "size": size}
        if self.count == 1:
            out.update(placed[0])
        else:
            out["placed"] = placed
        return out

    # -- the critic's checks ------------------------------------------------------------------
    def min_area(self, lim) -> float:
        """The smallest blob (fraction of the image) that counts as one of this op's objects."""
        small = not self.person and self.resolved_size() == "small"
        return lim.min_new_object / (10.0 if small else 1.0)

    def checks(self, jc: JudgeContext) -> list[Check]:
        lim = jc.limits
        o, c = jc.original, jc.candidate
        others = jc.others(self)
        blobs = new_blobs(jc)
        changed, labels, sizes = blobs["changed"], blobs["labels"], blobs["sizes"]
        mine = blobs["claims"][id(self)]  # this op's own blobs (label - 1), largest first
        min_area = self.min_area(lim)
        name = self.target_object or (self.shape if self.shape != "sprite" else self.kind)
        if self.person:
            name = "person"
        n = float(changed.size)
        if self.count == 1:
            area = float(sizes[mine[0]]) / n if mine else blobs["largest_left"][id(self)]
            checks = [Check(f"new {name} area (fraction of image; its own blob)" if mine else
                            f"new {name} area (fraction of image; no blob of its size, the largest left)",
                            area, min_area, True, "change")]
        else:
            # overlapping copies merge into one blob: at least half the count apart, and the area of all
            big = [i for i in mine if sizes[i] / n >= min_area]
            total = float(sum(sizes[i] for i in big)) / n
            checks = [Check(f"new {name} blobs (of >= {min_area:.3g} of the image; asked {self.count})",
                            float(len(big)), float(-(-self.count // 2)), True, "change"),
                      Check(f"new {name} area (fraction of image; asked {self.count} x {min_area:.3g})", total,
                            self.count * min_area, True, "change")]
        if mine and blobs["clean"]:
            # too much: more new objects of this size than asked (where no light or geometry blurs the count)
            floor = max(min_area, 0.5 * min(float(sizes[i]) for i in mine) / n)
            extra = sum(1 for i in blobs["free"] if sizes[i] / n >= floor)
            checks.append(Check(f"new {name} blobs beyond the {self.count} asked (of >= {floor:.3g} of the image)",
                                float(extra), 0.0, False, "change"))
        around = np.zeros(changed.shape, bool)
        for i in mine:
            ys, xs = np.nonzero(labels == i + 1)
            around[max(0, ys.min() - 2): ys.max() + 3, max(0, xs.min() - 2): xs.max() + 3] = True
        if around.any():
            prior = jc.cache.get("added_mask")
            jc.cache["added_mask"] = around if prior is None else (prior | around)
            if not jc.aligned and not any(op.global_for(jc.camera) or op.name in ("relight", "resurface") for op in others):
                rest = ~(around | blobs["all_claimed"])
                checks.append(Check("MAE outside the new object" if self.count == 1 else "MAE outside the new objects",
                                    mae(o[rest], c[rest]), lim.max_keep_mae, False, "keep"))
        diff = blobs["diff"]
        if jc.keypoint is not None:
            x0, y0, x1, y1 = keypoint_box(o.shape, jc.keypoint)
            patch = changed[y0:y1, x0:x1]  # opened: a 1-pixel halo of a nearby edit is not a cover
            checks.append(Check("keypoint patch covered (fraction changed)", float(patch.mean()),
                                lim.max_patch_changed, False, "keep"))
        if jc.mat is not None and jc.mat.objects.any():
            occluded = float((diff[jc.mat.objects] > lim.diff_threshold).mean())
            checks.append(Check("objects on the mat occluded (fraction)", occluded, lim.max_objects_occluded, False, "keep"))
        return checks

    def describe(self) -> str:
        what = [] if self.person else [self.target_object or self.shape]
        if self.color is not None:
            what.append(str(self.color))
        if self.size != "auto" and not self.person:
            what.append(self.size)
        if self.shape != "sprite" and self.target_object:
            what.append(f"as a {self.shape}")
        if self.count != 1:
            what.append(f"count {self.count}")
        if self.placement != "auto":
            what.append(self.placement.replace("_", " "))
        return f"{self.name}({', '.join(what)})"

    def prompt(self, camera: str) -> str:
        if self.person:
            who = "a person" if self.count == 1 else f"{self.count} people"
            return (f"Add {who} behind the platform, realistically interacting with it, fitting seamlessly into "
                    f"the environment. Only the {'person' if self.count == 1 else 'people'} should be added.")
        n = "a" if self.count == 1 else str(self.count)
        size = "" if self.size == "auto" else f"{self.size} "
        col = f"{self.color} " if self.color is not None else ""
        obj = self.target_object or self.shape
        where = {"auto": "at the edge of the pink mat", "mat_edge": "at the edge of the pink mat",
                 "on_mat": "on the pink mat", "behind": "behind the pink mat", "front": "in front of the pink mat",
                 "left": "left of the pink mat", "right": "right of the pink mat"}[self.placement]
        return (f"Add {n} {size}{col}{obj}{'' if self.count == 1 else 's'} {where}, without occluding any of the "
                f"objects on the mat. Only the new object{'' if self.count == 1 else 's'} should be added.")


@dataclass(frozen=True)
class AddPerson(AddObject):
    """``count`` people (the person sprite, shirt in ``color``), behind the table by default."""

    name = "add_person"
    kind = "person"

    def validate(self) -> None:
        if self.shape != "sprite":
            raise ProgramError(f"{self.where('shape')}: a person is drawn from its sprite")
        super().validate()


ADDERS = ("add_object", "add_person")


def new_blobs(jc: JudgeContext) -> dict[str, Any]:
    """The new objects of one candidate, shared out among the program's add ops (cached per candidate).

    Changed pixels: those the original (under a light or exposure change in the program: its per-band
    colour fit, :func:`photometric_fit`) does not explain, nor a recolour (a resurfaced pixel in the
    new colour, ``Resurface.explained``: a mug added on a recoloured mat stays a change), opened by
    one pixel; their connected regions are the blobs. People take the largest blobs first, then large
    objects, then small ones (program order within each), each op up to ``count`` of those left of
    at least its minimum area (a person never takes a mug's blob)."""
    if "object_blobs" in jc.cache:
        return jc.cache["object_blobs"]
    lim = jc.limits
    o, c = jc.original, jc.candidate
    ops = list(jc.program.ops)
    rest = [op for op in ops if op.name not in ADDERS]
    photometric = any(op.name in ("relight", "camera") for op in rest)
    ref = photometric_fit(o, c) if photometric else o
    diff = np.abs(ref.astype(np.int16) - c.astype(np.int16)).max(-1)
    changed = diff > lim.diff_threshold
    for op in rest:
        if op.name == "resurface":  # the recoloured pixels are the recolour's; an object on the surface is not
            region = op.region(jc)
            if region is not None:
                changed &= ~dilate(op.explained(jc, region))
    changed = opening(changed)
    labels, count = ndimage.label(changed)
    sizes = np.bincount(labels.ravel(), minlength=count + 1)[1:]
    free = [int(i) for i in np.argsort(-sizes, kind="stable")]
    adders = [op for op in ops if op.name in ADDERS]
    rank = {id(op): (0 if op.person else 1 if op.resolved_size() == "large" else 2, k) for k, op in enumerate(adders)}
    claims: dict[int, list[int]] = {}
    n = float(changed.size)
    largest: dict[int, float] = {}  # an op with no blob of its size: the largest one left, for its label
    for op in sorted(adders, key=lambda a: rank[id(a)]):
        mine = [i for i in free if sizes[i] / n >= op.min_area(lim)][: op.count]
        claims[id(op)] = mine
        largest[id(op)] = float(sizes[free[0]]) / n if free and not mine else 0.0
        free = [i for i in free if i not in mine]
    claimed = np.isin(labels, [i + 1 for m in claims.values() for i in m])
    out = {"changed": changed, "diff": diff, "labels": labels, "sizes": sizes, "claims": claims, "free": free,
           "largest_left": largest,
           "all_claimed": dilate(claimed, 2),
           # no light, exposure or geometry changes the image's other pixels: an extra blob is an extra object
           "clean": not photometric and not any(op.geometric for op in rest)}
    jc.cache["object_blobs"] = out
    return out


def photometric_fit(o: np.ndarray, c: np.ndarray, bands: int = 16) -> np.ndarray:
    """(H, W, 3) uint8: the original mapped onto the candidate by a per-band regression of each
    candidate channel on the original's (r, g, b, luminance^2, 1) (robust: refitted without the worst
    15% residuals), i.e. what a light or exposure change alone would make of it; what it leaves
    unexplained is a local change (a new object)."""
    h = o.shape[0]
    of, cf = o.astype(np.float32) / 255.0, c.astype(np.float32)
    lum = (of @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    feats = np.concatenate([of, lum ** 2, np.ones_like(lum)], axis=-1)  # (H, W, 5)
    out = np.empty_like(cf)
    edges = np.linspace(0, h, bands + 1).astype(int)
    for b0, b1 in zip(edges[:-1], edges[1:]):
        x = feats[b0:b1].reshape(-1, 5)
        for ch in range(3):
            y = cf[b0:b1, :, ch].ravel()
            keep = np.ones(len(y), bool)
            for _ in range(2):
                coef, *_ = np.linalg.lstsq(x[keep], y[keep], rcond=None)
                res = np.abs(x @ coef - y)
                keep = res <= np.quantile(res, 0.85)
            out[b0:b1, :, ch] = (x @ coef).reshape(b1 - b0, -1)
    return u8(out)
