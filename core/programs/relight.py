"""``relight``: a change of the light: its colour, intensity (dimmer or brighter), colour
temperature, and where it falls (the whole image, the lower half as appendix A asks of the
overhead camera, the upper half, or a gradient from the left or right side).

With only a ``color`` and ``region = "auto"`` it is the paper's lighting factor, pixel for pixel
the edit of earlier releases (:func:`lighting`): the scene's luminance in the light's colour,
blended in with a strength drawn per candidate, in the bottom half of the overhead image (a
feathered seam at 45-55% of H) and the whole wrist image.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..editors.colors import chroma, luminance, parse_color
from ..editors.mat import keypoint_box
from .base import Check, EditContext, JudgeContext, Op, ProgramError, amount_checks, band, choice, color_or_none, fmt, number

REGIONS = ("auto", "whole", "lower", "upper", "left", "right")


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
    return u8(out), {"strength": round(float(strength), 4), "gain": round(float(gain), 4),
                     "region": region, "seam_y": round(float(seam), 2), "color": list(color)}


def kelvin_gains(kelvin: float) -> np.ndarray:
    """(3,) per-channel gains of a black-body light of ``kelvin`` relative to 6500 K daylight,
    scaled to keep luminance (an approximation of the Planckian locus in sRGB, good to a few %)."""
    def rgb(k: float) -> np.ndarray:
        t = k / 100.0
        r = 255.0 if t <= 66 else 329.7 * (t - 60) ** -0.1332
        g = 99.47 * np.log(t) - 161.12 if t <= 66 else 288.12 * (t - 60) ** -0.0755
        b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.52 * np.log(t - 10) - 305.04)
        return np.clip(np.array([r, g, b], np.float64), 1.0, 255.0)

    gains = rgb(kelvin) / rgb(6500.0)
    return (gains / (gains @ np.array([0.299, 0.587, 0.114]))).astype(np.float32)


def region_weight(shape: tuple[int, ...], region: str, rng: np.random.Generator) -> tuple[np.ndarray, dict]:
    """(H, W, 1) float weight of the light's reach in [0, 1] and how it was drawn."""
    h, w = shape[:2]
    if region == "whole":
        return np.ones((h, w, 1), np.float32), {"region": "whole image"}
    if region in ("lower", "upper"):
        seam = rng.uniform(0.45, 0.55) * h
        feather = max(1.0, 0.06 * h)
        ys = np.arange(h, dtype=np.float32)[:, None, None]
        wgt = np.clip((ys - seam) / feather + 0.5, 0.0, 1.0)
        wgt = wgt if region == "lower" else 1.0 - wgt
        return np.broadcast_to(wgt, (h, w, 1)).astype(np.float32), {"region": f"{region} half", "seam_y": round(float(seam), 2)}
    xs = np.linspace(0.0, 1.0, w, dtype=np.float32)[None, :, None]
    ramp = 1.0 - xs if region == "left" else xs  # the light falls from that side
    low = rng.uniform(0.1, 0.25)
    wgt = low + (1.0 - low) * ramp
    return np.broadcast_to(wgt, (h, w, 1)).astype(np.float32), {"region": f"gradient from the {region}", "far_weight": round(float(low), 3)}


def lit_rows(shape: tuple[int, ...], region: str) -> tuple[slice, slice]:
    """(rows, cols) where the light is measured: the region with most of its weight."""
    h, w = shape[:2]
    if region == "lower":
        return slice(int(0.55 * h), h), slice(0, w)
    if region == "upper":
        return slice(0, int(0.45 * h)), slice(0, w)
    if region == "left":
        return slice(0, h), slice(0, int(0.45 * w))
    if region == "right":
        return slice(0, h), slice(int(0.55 * w), w)
    return slice(0, h), slice(0, w)


def kept_rows(shape: tuple[int, ...], region: str) -> tuple[slice, slice] | None:
    """Where the light must not reach (overhead top 40% for the lower half, ...), or None."""
    h, w = shape[:2]
    if region == "lower":
        return slice(0, int(0.40 * h)), slice(0, w)
    if region == "upper":
        return slice(int(0.60 * h), h), slice(0, w)
    return None


@dataclass(frozen=True)
class Relight(Op):
    """A light change. ``color``: the light's colour (None = white); ``intensity``: x nominal
    (0.5 = half as bright, 1.5 = brighter; None with a colour = appendix A's "extremely intense");
    ``temperature``: kelvin (2700 warm .. 8000 cool); ``region``: where it falls."""

    name = "relight"
    kind = "lighting"

    color: Any = None
    intensity: float | None = None
    temperature: float | None = None
    region: str = "auto"

    def validate(self) -> None:
        object.__setattr__(self, "color", color_or_none(self.color, self.where("color")))
        object.__setattr__(self, "intensity", number(self.intensity, self.where("intensity"), 0.05, 4.0, allow_none=True))
        object.__setattr__(self, "temperature", number(self.temperature, self.where("temperature"), 1500, 15000, allow_none=True))
        choice(self.region, self.where("region"), REGIONS)
        if self.color is None and self.intensity is None and self.temperature is None:
            raise ProgramError("op 'relight': needs a color, an intensity or a temperature (fields 'color', "
                               "'intensity', 'temperature')")

    @property
    def legacy(self) -> bool:
        """Appendix A's coloured light exactly (the paper's lighting factors)."""
        return self.color is not None and self.intensity is None and self.temperature is None and self.region == "auto"

    def resolved_region(self, camera: str) -> str:
        """"auto": appendix A's coloured light falls on the overhead image's lower half and the
        whole wrist image; a light of another intensity or temperature on the whole image."""
        if self.region != "auto":
            return self.region
        if self.intensity is None and self.temperature is None:
            return "lower" if camera == "overhead" else "whole"
        return "whole"

    def global_for(self, camera: str) -> bool:
        return self.resolved_region(camera) in ("whole", "left", "right")

    def apply(self, ctx: EditContext, rng: np.random.Generator) -> dict[str, Any]:
        s = ctx.settings
        if self.legacy:
            strength = rng.uniform(*s.light_strength)
            ctx.image, params = lighting(ctx.image, parse_color(self.color), ctx.camera, strength, rng)
            return params
        f = ctx.image.astype(np.float32)
        weight, params = region_weight(f.shape, self.resolved_region(ctx.camera), rng)  # (H, W, 1)
        if self.color is not None:
            strength = rng.uniform(*s.light_strength)
            tinted, cparams = lighting(ctx.image, parse_color(self.color), "wrist", strength, rng)  # whole image
            f = f * (1 - weight) + tinted.astype(np.float32) * weight
            params.update(color=cparams["color"], strength=cparams["strength"], gain=cparams["gain"])
        if self.temperature is not None:  # the light's colour: channel gains that keep luminance
            wb = kelvin_gains(self.temperature)
            f = f * (1.0 + (wb[None, None, :] - 1.0) * weight)
            params["temperature"] = self.temperature
            params["gains"] = [round(float(v), 4) for v in wb]
        if self.intensity is not None:  # its intensity: a luminance gain (a tone curve when brighter)
            drawn = float(self.intensity * rng.uniform(0.92, 1.08))
            params["intensity"] = round(drawn, 4)
            lum = luminance(np.clip(f, 0, 255)) / 255.0  # (H, W)
            g = 1.0 + (drawn - 1.0) * weight[..., 0]
            new = np.where(g > 1.0, lum * g / (1.0 + (g - 1.0) * lum), lum * g)
            f = f * (new / np.maximum(lum, 1e-3))[..., None]
        ctx.image = u8(f)
        return params

    # -- the critic's checks ------------------------------------------------------------------
    def checks(self, jc: JudgeContext) -> list[Check]:
        lim = jc.limits
        o, c = jc.original, jc.candidate
        region = self.resolved_region(jc.camera)
        rows, cols = lit_rows(o.shape, region)
        skip = jc.cache.get("added_mask")  # pixels of objects another op added
        keep_px = np.ones(o.shape[:2], bool) if skip is None else ~skip
        sel = keep_px[rows, cols]
        lo, lc = o[rows, cols][sel].reshape(-1, 3), c[rows, cols][sel].reshape(-1, 3)
        checks: list[Check] = []
        if self.color is not None or self.temperature is not None:
            if self.color is not None:
                color = np.array(parse_color(self.color), np.float32)
                label = str(self.color)
            else:
                color = 255.0 * kelvin_gains(self.temperature) / kelvin_gains(self.temperature).max()
                label = f"{self.temperature:g} K"
            direction = chroma(color) - 1.0 / 3.0
            norm = float(np.linalg.norm(direction))
            delta = chroma(lc).mean(0) - chroma(lo).mean(0)
            if norm > 0.02:
                shift = float(delta @ direction / norm)
            else:  # white / grey light: brighter, not tinted
                shift = float((luminance(lc).mean() - luminance(lo).mean()) / 255.0)
            # the label says what was asked and what the check measures (not another channel's number)
            name = f"light shift toward {label} (chromaticity; asked a {label} light, measured {shift:+.3f})"
            limit = lim.min_light_shift if self.color is not None else 0.5 * lim.min_light_shift
            checks.append(Check(name, shift, limit, True, "change"))
        if self.intensity is not None:
            checks += self.intensity_checks(float(luminance(lc).mean() / max(1.0, luminance(lo).mean())), jc,
                                            luminance(lo) / 255.0)
        checks.append(Check("lit-region structure", corr(luminance(lo), luminance(lc)), lim.min_structure, True, "keep"))
        kept = kept_rows(o.shape, region)
        others_global = any(op.global_for(jc.camera) for op in jc.others(self))
        if kept is not None and not others_global:
            checks.append(Check("top-40% MAE" if self.region == "auto" else "unlit-region MAE",
                                mae(o[kept], c[kept]), lim.max_keep_mae, False, "keep"))
        if jc.keypoint is not None:
            x0, y0, x1, y1 = keypoint_box(o.shape, jc.keypoint)
            po, pc = luminance(o[y0:y1, x0:x1]), luminance(c[y0:y1, x0:x1])
            if po.std() > 3:  # the target still stands out: its patch's contrast is not washed out
                limit = lim.min_contrast * min(1.0, self.intensity or 1.0)
                checks.append(Check("keypoint-patch contrast ratio", float(pc.std() / po.std()), limit, True, "keep"))
        return checks

    def intensity_checks(self, ratio: float, jc: JudgeContext, lum: np.ndarray | None = None) -> list[Check]:
        """The measured brightness ratio against the asked intensity, two-sided: dimmer within
        ``amount_tolerance`` of the asked log change (at least 0.1 either side: x0.5 passes for
        0.35-0.71, x0.9 for 0.81-0.99); brighter within the tolerance of the change the asked gain
        makes of this image through the editor's tone curve (``lum`` the original's lit luminance in
        [0, 1]: x1.5 of a mid-grey scene is a ratio of ~1.2, so 1.1-1.3 passes). With a colour, or another op that
        changes every pixel's brightness (exposure, haze), the luminance ratio is not the intensity's
        alone: only its direction is checked (at least half-way / a quarter of the way)."""
        i, tol = self.intensity, jc.limits.amount_tolerance
        what = "brightness ratio of the lit region"
        mixed = self.color is not None or any(op.name == "camera" and (op.exposure != 1.0 or op.haze)
                                              for op in jc.others(self))
        if i < 1:
            if mixed:
                return [Check(f"{what}: asked x{fmt(i)}, measured x{ratio:.2f} (at most)", ratio,
                              1.0 - 0.5 * (1.0 - i), False, "change")]
            d = max(tol * abs(np.log(i)), 0.1)
            return amount_checks(what, ratio, f"x{fmt(i)}", float(i * np.exp(-d)), float(min(i * np.exp(d), 0.995)))
        lo = 1.0 + 0.25 * (i - 1.0)
        if mixed or lum is None or not lum.size:
            return [Check(f"{what}: asked x{fmt(i)}, measured x{ratio:.2f} (at least)", ratio, lo, True, "change")]
        expected = float((lum * i / (1.0 + (i - 1.0) * lum)).mean() / max(float(lum.mean()), 1e-3))
        lo, hi = band(expected, tol, 0.02)
        return amount_checks(what, ratio, f"x{fmt(i)} (x{expected:.2f} through the tone curve)", lo, hi)

    def describe(self) -> str:
        parts = []
        if self.color is not None:
            parts.append(str(self.color) if not isinstance(self.color, list) else f"rgb{tuple(self.color)}")
        if self.intensity is not None:
            parts.append(f"intensity {fmt(self.intensity)}")
        if self.temperature is not None:
            parts.append(f"{fmt(self.temperature)} K")
        if self.region != "auto":
            parts.append(f"region {self.region}")
        return f"relight({', '.join(parts)})"

    def prompt(self, camera: str) -> str:
        where = {"auto": "the bottom half of the image" if self.resolved_region(camera) == "lower" else "the entire image",
                 "whole": "the entire image", "lower": "the bottom half of the image", "upper": "the top half of the image",
                 "left": "the image, falling from the left side", "right": "the image, falling from the right side"}[self.region]
        what = []
        if self.color is not None:
            what.append(f"an extremely intense {self.color} light" if self.intensity is None else f"a {self.color} light")
        if self.intensity is not None:
            what.append("dimmer light (" + fmt(self.intensity) + "x)" if self.intensity < 1 else
                        "brighter light (" + fmt(self.intensity) + "x)")
        if self.temperature is not None:
            what.append(f"a {fmt(self.temperature)} K colour temperature")
        return f"Relight {where} with {' and '.join(what)}, keeping every object and texture."


def u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def mae(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0:
        return 0.0
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.ravel().astype(np.float64), b.ravel().astype(np.float64)
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 1.0
