"""``geometry``: a moved table or camera as an image transform: zoom in (a higher, nearer table) or
out (a lower, farther one) about the table, shift, and a small rotation.

Zooming in crops a window around the table's centre and resizes it back (:func:`zoom_on`, pixel
for pixel the table-height edit of earlier releases). Zooming out, shifting and rotating map each
output pixel back into the input (bilinear) and fill what the camera would newly see by
replicating the image's border: the offline editor cannot know what lies outside the frame.

The critic estimates the transform by matching transformed originals to the candidate over the
pixels that no recolouring can explain away (the mat excluded), then judges every other op of the
program in that aligned frame.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
from PIL import Image

from ..editors.mat import keypoint_box, pink_mask
from ..lazymodule import lazy
from .base import Check, EditContext, JudgeContext, Op, ProgramError, amount_checks, band, choice, fmt, number
from ..masks import dilate, erode
from .relight import mae

ndimage = lazy("scipy.ndimage")  # only the calls that need it import it (core/lazymodule.py)

CENTERS = ("table", "image")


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


def affine(img: np.ndarray, center: tuple[float, float], zoom: float, shift: tuple[float, float],
           rotate_deg: float, order: int = 1) -> np.ndarray:
    """Output pixel p shows input pixel C + R(-a) (p - C - t) / z; outside the input: the border."""
    h, w = img.shape[:2]
    a = np.deg2rad(rotate_deg)
    ca, sa = np.cos(a), np.sin(a)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    dx, dy = xx - center[0] - shift[0], yy - center[1] - shift[1]
    sx = center[0] + (ca * dx + sa * dy) / zoom
    sy = center[1] + (-sa * dx + ca * dy) / zoom
    if img.ndim == 2:
        return ndimage.map_coordinates(img, [sy, sx], order=order, mode="nearest")
    chans = [ndimage.map_coordinates(img[..., k].astype(np.float32), [sy, sx], order=order, mode="nearest")
             for k in range(img.shape[2])]
    return np.clip(np.rint(np.stack(chans, -1)), 0, 255).astype(img.dtype)


def forward(point: tuple[float, float], center: tuple[float, float], zoom: float, shift: tuple[float, float],
            rotate_deg: float) -> tuple[float, float]:
    """Where an input pixel lands: C + t + z R(a) (p - C)."""
    a = np.deg2rad(rotate_deg)
    dx, dy = point[0] - center[0], point[1] - center[1]
    return (center[0] + shift[0] + zoom * (np.cos(a) * dx - np.sin(a) * dy),
            center[1] + shift[1] + zoom * (np.sin(a) * dx + np.cos(a) * dy))


@dataclass(frozen=True)
class Geometry(Op):
    """``zoom`` (> 1 nearer / higher table, < 1 farther / lower), ``shift`` [dx, dy] as fractions of
    the image size (+x right, +y down), ``rotate`` degrees (counter-clockwise on screen), about
    ``center`` = the table (the mat's centre) or the image's."""

    name = "geometry"
    geometric = True
    kind = "geometry"

    zoom: float = 1.0
    shift: tuple = (0.0, 0.0)
    rotate: float = 0.0
    center: str = "table"

    def validate(self) -> None:
        number(self.zoom, self.where("zoom"), 0.5, 3.0)
        if not isinstance(self.shift, (list, tuple)) or len(self.shift) != 2:
            raise ProgramError(f"{self.where('shift')} must be [dx, dy] (fractions of the image size), got {self.shift!r}")
        object.__setattr__(self, "shift", tuple(number(v, self.where("shift"), -0.4, 0.4) for v in self.shift))
        number(self.rotate, self.where("rotate"), -30.0, 30.0)
        choice(self.center, self.where("center"), CENTERS)
        if self.zoom == 1.0 and self.shift == (0.0, 0.0) and self.rotate == 0.0:
            raise ProgramError("op 'geometry': changes nothing (fields 'zoom', 'shift', 'rotate' are all neutral)")

    @property
    def legacy(self) -> bool:
        """A zoom in about the table only: the paper's table-height edit."""
        return self.zoom >= 1.0 and self.shift == (0.0, 0.0) and self.rotate == 0.0

    def global_for(self, camera: str) -> bool:
        return False  # the critic aligns the frame first

    def _center(self, ctx_or_mat, shape) -> tuple[float, float]:
        if self.center == "table" and ctx_or_mat is not None:
            return ctx_or_mat.centroid
        return (shape[1] / 2.0, shape[0] / 2.0)

    def apply(self, ctx: EditContext, rng: np.random.Generator) -> dict[str, Any]:
        j = ctx.settings.zoom_jitter
        from ..editors.mat import MatNotFoundError
        try:
            mat = ctx.mat() if self.center == "table" else None
        except MatNotFoundError:
            if self.zoom != 1.0:
                raise
            mat = None
        center = self._center(mat, ctx.image.shape)
        z = 1.0 + (self.zoom - 1.0) * rng.uniform(1 - j, 1 + j)
        if self.legacy:
            ctx.image, params = zoom_on(ctx.image, center, z, ctx.keypoint)
            ctx.warps.append(lambda m, c=center, z=z: zoom_on(m.astype(np.uint8) * 255, c, z)[0] > 127)
            if ctx.keypoint is not None:
                ctx.keypoint = tuple(params["keypoint_after"])
            return params
        h, w = ctx.image.shape[:2]
        s = rng.uniform(1 - j, 1 + j)
        t = (self.shift[0] * w * s, self.shift[1] * h * s)
        r = self.rotate * rng.uniform(1 - j, 1 + j)
        ctx.image = affine(ctx.image, center, z, t, r)
        ctx.warps.append(lambda m, c=center, z=z, t=t, r=r: affine(m.astype(np.float32), c, z, t, r) > 0.5)
        params: dict[str, Any] = {"zoom": round(float(z), 4), "shift_px": [round(t[0], 2), round(t[1], 2)],
                                  "rotate": round(float(r), 3), "center": [round(center[0], 2), round(center[1], 2)]}
        if ctx.keypoint is not None:
            ctx.keypoint = forward(ctx.keypoint, center, z, t, r)
            params["keypoint_after"] = [round(ctx.keypoint[0], 2), round(ctx.keypoint[1], 2)]
        return params

    # -- the critic: estimate the transform, then check it ------------------------------------
    def estimate(self, orig: np.ndarray, cand: np.ndarray, mat, keypoint, lim, table: dict,
                 photometric: bool = False) -> dict[str, Any]:
        """Best-matching transform of ``orig`` to ``cand`` over the non-mat pixels: the checks, the
        aligned original, its mat region and keypoint, and a mask warp (see the module docstring).
        ``photometric``: another op of the program changes the light (or exposure): each transformed
        original is first fitted to the candidate's colours band by band (:func:`band_fit`), so that
        the match error measures the geometry, not the light."""
        h, w = orig.shape[:2]
        centers = [mat.centroid if mat is not None else (w / 2.0, h / 2.0), (w / 2.0, h / 2.0)]
        if "original" not in table:  # the table is one original's, shared by its candidates
            pink1 = pink_mask(orig)[..., None].astype(np.uint8) * 255
            # the original with its pink mask as a 4th band: one resize moves both (band by band the
            # same pixels as zoom_on's of each)
            both = np.concatenate([orig, pink1], -1) if orig.dtype == np.uint8 and orig.shape[2:] == (3,) else None
            table["original"] = (pink1, both)
        pink1, both = table["original"]
        errors: dict = {}

        def transform(key):
            """(the transformed original, its transformed pink mask (H, W) uint8)"""
            z, tx, ty, r, ci = key
            if self.legacy and both is not None:
                out = _zoom_bands(both, centers[ci], z)
                return np.ascontiguousarray(out[..., :3]), out[..., 3]
            if self.legacy:
                return zoom_on(orig, centers[ci], z, None)[0], zoom_on(np.repeat(pink1, 3, -1), centers[ci], z, None)[0][..., 0]
            return affine(orig, centers[ci], z, (tx, ty), r), affine(pink1, centers[ci], z, (tx, ty), r)[..., 0]

        def score(key) -> None:
            if key in errors:
                return
            if key not in table:
                zo, zp = transform(key)
                keep = ~dilate(zp > 64)
                table[key] = (zo, zp > 160, keep, _Kept(keep)) if keep.mean() >= 0.05 else None
            e = table[key]
            if e is not None:
                zo, zmask, keep, kept = e
                ref = band_fit(zo, cand, keep) if photometric else zo
                errors[key] = (kept.mae(ref, cand), zo, zmask, ref)

        tol = lim.amount_tolerance
        if self.legacy:  # the table-height search: zooms 1 to past the asked one's tolerance, both centres
            for z in np.arange(1.0, max(1.6, 1 + 2.2 * (self.zoom - 1)) + 1e-6, 0.05):
                for ci in range(len(centers)):
                    score((round(float(z), 3), 0.0, 0.0, 0.0, ci))
            # a fine grid from no zoom to past the asked one's tolerance (a 1.03 lies between the coarse steps)
            fine = max(0.004, (self.zoom - 1) / 10)
            for z in np.arange(1.0, 1 + 2 * (self.zoom - 1) + 0.0201, fine):
                for ci in range(len(centers)):
                    score((round(float(z), 4), 0.0, 0.0, 0.0, ci))
            if errors:
                zc, _, _, _, cc = min(errors, key=lambda k: errors[k][0])
                for z in np.arange(max(1.0, zc - 0.04), zc + 0.041, 0.01):
                    score((round(float(z), 3), 0.0, 0.0, 0.0, cc))
        else:
            ci = 0 if self.center == "table" else 1
            step = float(np.clip(abs(self.zoom - 1) / 8, 0.005, 0.02))
            zs = np.arange(min(1.0, 1 + 2 * (self.zoom - 1)), max(1.0, 1 + 2 * (self.zoom - 1)) + 1e-6, step) \
                if self.zoom != 1.0 else np.array([1.0])
            fr = np.linspace(0.0, 2.0, 21)  # fractions of the asked shift / rotation: too little to too much
            shifts = [(f * self.shift[0] * w, f * self.shift[1] * h) for f in fr] if self.shift != (0.0, 0.0) else [(0.0, 0.0)]
            rots = [f * self.rotate for f in fr] if self.rotate else [0.0]
            for z in zs:
                for tx, ty in shifts:
                    for r in rots:
                        score((round(float(z), 3), round(tx, 2), round(ty, 2), round(r, 3), ci))
        if not errors:
            return {"checks": [Check("transformed non-mat pixels", 0.0, 1.0, True, "change")]}
        best = min(errors, key=lambda k: errors[k][0])
        err_best, zo_best, zmat, ref_best = errors[best]
        identity = [v[0] for k, v in errors.items() if k[0] == 1.0 and k[1] == 0.0 and k[2] == 0.0 and k[3] == 0.0]
        err_none = min(identity) if identity else mae(orig, cand)
        z_best, tx, ty, r, ci = best
        checks: list[Check] = []
        match = f"match MAE {err_best:.1f} vs {err_none:.1f} {'unzoomed' if self.legacy else 'unmoved'}"
        if self.zoom != 1.0:
            lo, hi = band(self.zoom, tol, 0.01)
            what = "estimated zoom" if self.legacy else f"estimated zoom {'in' if self.zoom > 1 else 'out'}"
            checks += amount_checks(f"{what} ({match})", z_best, fmt(self.zoom), lo, hi)
        if self.shift != (0.0, 0.0):
            asked = float(np.hypot(self.shift[0] * w, self.shift[1] * h))
            lo, hi = band(asked, tol, 1.5, neutral=0.0)
            checks += amount_checks(f"estimated shift in px ({match})", float(np.hypot(tx, ty)), f"{asked:.1f} px", lo, hi)
        if self.rotate:
            lo, hi = band(abs(self.rotate), tol, 1.5, neutral=0.0)
            checks += amount_checks(f"estimated rotation in deg ({match})", abs(r), f"{abs(self.rotate):g} deg", lo, hi)
        checks.append(Check("zoomed match MAE" if self.legacy else "transformed match MAE", err_best,
                            1.5 * lim.max_keep_mae, False, "keep"))
        center = centers[ci]
        if self.legacy:
            kp_after = None
            if keypoint is not None:
                kp_after = tuple(zoom_on(orig, center, z_best, keypoint)[1]["keypoint_after"])

            def warp(m, c=center, z=z_best):
                return zoom_on(m.astype(np.uint8) * 255, c, z)[0] > 127
        else:
            kp_after = None if keypoint is None else forward(keypoint, center, z_best, (tx, ty), r)

            def warp(m, c=center, z=z_best, t=(tx, ty), rr=r):
                return affine(m.astype(np.float32), c, z, t, rr) > 0.5
        if kp_after is not None:
            kx, ky = kp_after
            if 0 <= kx < w and 0 <= ky < h:
                x0, y0, x1, y1 = keypoint_box(orig.shape, (kx, ky))
                keep = ~dilate(zmat)[y0:y1, x0:x1]
                if keep.any():
                    checks.append(Check("keypoint-patch (moved by the zoom, off-mat pixels) MAE",
                                        mae(ref_best[y0:y1, x0:x1][keep], cand[y0:y1, x0:x1][keep]),
                                        2 * lim.max_keep_mae, False, "keep"))
            else:
                checks.append(Check("keypoint still in view", 0.0, 1.0, True, "keep"))
        return {"checks": checks, "original": zo_best, "mat_region": erode(zmat),
                "keypoint": kp_after, "warp": warp}

    def checks(self, jc: JudgeContext) -> list[Check]:
        return list(jc.cache.get("geometry_checks", []))  # made by estimate(), which aligned the frame

    def describe(self) -> str:
        parts = []
        if self.zoom != 1.0:
            parts.append(f"zoom {'in' if self.zoom > 1 else 'out'} {fmt(self.zoom)}")
        if self.shift != (0.0, 0.0):
            parts.append(f"shift {fmt(self.shift[0])}, {fmt(self.shift[1])}")
        if self.rotate:
            parts.append(f"rotate {fmt(self.rotate)} deg")
        if self.center != "table":
            parts.append("about the image centre")
        return f"geometry({', '.join(parts)})"

    def prompt(self, camera: str) -> str:
        bits = []
        if self.zoom > 1:
            bits.append("Zoom in on the table, as if it were higher and nearer the camera")
        elif self.zoom < 1:
            bits.append("Zoom out from the table, as if it were lower and farther from the camera")
        if self.shift != (0.0, 0.0):
            bits.append("shift the view as if the camera had moved")
        if self.rotate:
            bits.append(f"rotate the view by {fmt(self.rotate)} degrees")
        return ", ".join(bits) + "."


def band_fit(src: np.ndarray, dst: np.ndarray, mask: np.ndarray, bands: int = 16) -> np.ndarray:
    """(H, W, 3) uint8: ``src`` mapped onto ``dst``'s colours by a gain and offset per channel in each
    of ``bands`` horizontal bands (least squares over ``mask``): what a light change (a coloured
    lower half, a dimmer scene, an exposure) makes of ``src``, so that what is left is geometry."""
    h = src.shape[0]
    s, d = src.astype(np.float32), dst.astype(np.float32)
    out = s.copy()
    edges = np.linspace(0, h, bands + 1).astype(int)
    for b0, b1 in zip(edges[:-1], edges[1:]):
        m = mask[b0:b1]
        if m.sum() < 8:
            continue
        x, y = s[b0:b1][m], d[b0:b1][m]  # (N, 3)
        mx, my = x.mean(0), y.mean(0)
        var = ((x - mx) ** 2).mean(0)
        gain = np.where(var > 1.0, ((x - mx) * (y - my)).mean(0) / np.maximum(var, 1e-6), 1.0)
        out[b0:b1] = (s[b0:b1] - mx) * gain + my
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def _zoom_bands(img: np.ndarray, center: tuple[float, float], zoom: float) -> np.ndarray:
    """:func:`zoom_on`'s crop and resize of an (H, W, 4) uint8 image, its 4 bands resized alike."""
    h, w = img.shape[:2]
    cw, ch = w / zoom, h / zoom
    x0 = float(np.clip(center[0] - cw / 2, 0, w - cw))
    y0 = float(np.clip(center[1] - ch / 2, 0, h - ch))
    im = Image.frombytes("RGBX", (w, h), np.ascontiguousarray(img).tobytes())
    return np.asarray(im.resize((w, h), Image.BILINEAR, box=(x0, y0, x0 + cw, y0 + ch)), dtype=np.uint8)


class _Kept:
    """An (H, W) mask of kept pixels, made once per transform and shared by a call's candidates:
    :meth:`mae` is ``mae(a[keep], b[keep])`` of two (H, W, 3) uint8 images without the copies."""

    def __init__(self, keep: np.ndarray) -> None:
        self.keep = keep
        self.keep3 = np.repeat(keep[..., None].astype(np.uint8), 3, -1)
        self.n = int(keep.sum()) * 3

    def mae(self, a: np.ndarray, b: np.ndarray) -> float:
        """The same float as ``mae``: its float32 sum of integer differences is exact while it stays
        below 2**24, and its mean divides that sum in float64 and rounds to float32; a larger sum (a
        large image) is left to ``mae`` itself."""
        if not self.n or a.dtype != np.uint8 or b.dtype != np.uint8:
            return mae(a[self.keep], b[self.keep])
        d = np.maximum(a, b) - np.minimum(a, b)
        d *= self.keep3
        total = int(d.sum(dtype=np.int64))
        if total >= 2 ** 24:
            return mae(a[self.keep], b[self.keep])
        return float(np.float32(total / self.n))


WarpFn = Callable[[np.ndarray], np.ndarray]
