"""``camera``: what the lens and sensor do to the whole image: defocus blur, sensor noise, an
exposure change (a gain that clips, as an over-exposed sensor does), haze or fog (a uniform veil,
since the offline editor has no depth), and a partial occlusion of the lens (a dark smudge from the
corner farthest from the target keypoint, so that the policy's target stays visible).

Applied in that order; each strength is jittered by +-15% per candidate.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..editors.colors import luminance
from ..editors.mat import keypoint_box
from ..lazymodule import lazy
from .base import Check, EditContext, JudgeContext, Op, ProgramError, amount_checks, band, fmt, number
from .relight import corr, u8

ndimage = lazy("scipy.ndimage")  # only the calls that need it import it (core/lazymodule.py)

FOG = 0.82 * 255.0  # the veil's grey level
SMUDGE = np.array([38.0, 34.0, 30.0], np.float32)  # a dark, slightly warm smear


def sharpness(img: np.ndarray) -> float:
    """Variance of the Laplacian of the luminance (higher = sharper)."""
    return float(ndimage.laplace(luminance(img.astype(np.float32))).var())


def estimate_blur(o: np.ndarray, c: np.ndarray, asked: float) -> float:
    """The Gaussian sigma (px) that best turns ``o`` into ``c`` (luminance MAE), searched from 0 to
    2.5 x the asked sigma in steps of a tenth of it."""
    lo_, lc = luminance(o.astype(np.float32)), luminance(c.astype(np.float32))
    best, best_err = 0.0, float(np.abs(lo_ - lc).mean())
    for s in np.linspace(0.1, 2.5, 25) * asked:
        err = float(np.abs(ndimage.gaussian_filter(lo_, s) - lc).mean())
        if err < best_err:
            best, best_err = float(s), err
    return round(best, 3)


def high_pass(img: np.ndarray) -> np.ndarray:
    f = img.astype(np.float32)
    return f - ndimage.gaussian_filter(f, sigma=(1.0, 1.0, 0))


@dataclass(frozen=True)
class Camera(Op):
    """``blur``: Gaussian sigma in pixels; ``noise``: std in 0-255 levels; ``exposure``: gain;
    ``haze``: veil weight in [0, 0.9]; ``occlusion``: fraction of the image a smudge covers."""

    name = "camera"
    kind = "camera"

    blur: float = 0.0
    noise: float = 0.0
    exposure: float = 1.0
    haze: float = 0.0
    occlusion: float = 0.0

    def validate(self) -> None:
        number(self.blur, self.where("blur"), 0.0, 6.0)
        number(self.noise, self.where("noise"), 0.0, 80.0)
        number(self.exposure, self.where("exposure"), 0.2, 4.0)
        number(self.haze, self.where("haze"), 0.0, 0.9)
        number(self.occlusion, self.where("occlusion"), 0.0, 0.6)
        if not (self.blur or self.noise or self.exposure != 1.0 or self.haze or self.occlusion):
            raise ProgramError("op 'camera': changes nothing (set one of 'blur', 'noise', 'exposure', 'haze', 'occlusion')")

    def global_for(self, camera: str) -> bool:
        return bool(self.blur or self.noise or self.exposure != 1.0 or self.haze)

    def apply(self, ctx: EditContext, rng: np.random.Generator) -> dict[str, Any]:
        f = ctx.image.astype(np.float32)
        params: dict[str, Any] = {}
        if self.exposure != 1.0:
            g = self.exposure * rng.uniform(0.92, 1.08)
            f = np.clip(f * g, 0, 255)
            params["exposure"] = round(float(g), 4)
        if self.haze:
            a = float(np.clip(self.haze * rng.uniform(0.85, 1.15), 0.0, 0.95))
            f = f * (1 - a) + FOG * a
            params["haze"] = round(a, 4)
        if self.blur:
            s = self.blur * rng.uniform(0.85, 1.15)
            f = ndimage.gaussian_filter(f, sigma=(s, s, 0))
            params["blur_sigma"] = round(float(s), 4)
        if self.noise:
            s = self.noise * rng.uniform(0.85, 1.15)
            f = f + rng.normal(0.0, s, f.shape).astype(np.float32)
            params["noise_std"] = round(float(s), 4)
        if self.occlusion:
            frac = float(np.clip(self.occlusion * rng.uniform(0.85, 1.15), 0.01, 0.7))
            mask, corner = self._smudge(f.shape, frac, ctx.keypoint, rng)
            f = f * (1 - mask[..., None]) + SMUDGE * mask[..., None]
            params.update(occlusion=round(frac, 4), corner=corner)
        ctx.image = u8(f)
        return params

    @staticmethod
    def _smudge(shape, frac: float, keypoint, rng) -> tuple[np.ndarray, str]:
        """(H, W) soft mask of an ellipse at the corner farthest from the keypoint covering ``frac``."""
        h, w = shape[:2]
        corners = {"top-left": (0.0, 0.0), "top-right": (w - 1.0, 0.0), "bottom-left": (0.0, h - 1.0),
                   "bottom-right": (w - 1.0, h - 1.0)}
        kp = keypoint if keypoint is not None else (w / 2.0 + rng.uniform(-1, 1), h / 2.0 + rng.uniform(-1, 1))
        name = max(corners, key=lambda k: np.hypot(corners[k][0] - kp[0], corners[k][1] - kp[1]))
        cx, cy = corners[name]
        # a quarter ellipse at the corner: area pi*a*b/4 = frac*H*W
        aspect = rng.uniform(0.7, 1.4)
        a = np.sqrt(4 * frac * h * w / (np.pi * aspect))
        b = a * aspect
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        d = np.sqrt(((xx - cx) / a) ** 2 + ((yy - cy) / b) ** 2)
        return np.clip((1.0 - d) / 0.12 + 0.5, 0.0, 1.0) * 0.95, name

    # -- the critic's checks ------------------------------------------------------------------
    def checks(self, jc: JudgeContext) -> list[Check]:
        lim = jc.limits
        o, c = jc.original, jc.candidate
        checks: list[Check] = []
        tol = lim.amount_tolerance
        if self.blur:
            ratio = sharpness(c) / max(sharpness(o), 1e-6)
            checks.append(Check(f"sharpness ratio (blur sigma {fmt(self.blur)} px)", ratio,
                                float(np.clip(1.0 / (1.0 + self.blur), 0.15, 0.8)), False, "change"))
            lo, hi = band(self.blur, tol, 0.25, neutral=0.0)
            checks += amount_checks("estimated blur sigma in px", estimate_blur(o, c, self.blur), f"{fmt(self.blur)} px",
                                    lo, hi)
        if self.noise:
            added = float((high_pass(c) - high_pass(o)).std())
            # the high-pass keeps ~90% of white noise's std (measured on the sample's images)
            lo, hi = band(0.9 * self.noise, tol, 1.0, neutral=0.0)
            checks += amount_checks("added high-frequency noise std", added, fmt(self.noise), lo, hi)
        if self.exposure != 1.0:
            ratio = float(luminance(c).mean() / max(1.0, luminance(o).mean()))
            e = self.exposure
            if e < 1:  # a gain: the brightness ratio is the gain, within the tolerance of its log
                d = max(tol * abs(np.log(e)), 0.1)
                lo, hi = float(e * np.exp(-d)), float(min(e * np.exp(d), 0.995))
            else:  # clipping compresses an over-exposure: from 40% of the asked gain to the gain + 50%
                lo, hi = 1.0 + 0.4 * (e - 1.0), 1.0 + (1.0 + tol) * (e - 1.0)
            checks += amount_checks("brightness ratio (exposure)", ratio, f"x{fmt(e)}", lo, hi)
        if self.haze:
            ratio = float(luminance(c).std() / max(1.0, luminance(o).std()))
            # a veil of weight a leaves 1 - a of the contrast
            lo, hi = band(1.0 - self.haze, tol, 0.05, neutral=1.0)
            checks += amount_checks("contrast ratio (haze)", ratio, f"veil {fmt(self.haze)}", max(lo, 0.0), hi)
        if self.occlusion:
            diff = np.abs(o.astype(np.int16) - c.astype(np.int16)).max(-1)
            dark = (luminance(c) < 70) & (diff > lim.diff_threshold)
            lo, hi = band(self.occlusion, tol, 0.01, neutral=0.0)
            checks += amount_checks("lens area smudged (fraction)", float(dark.mean()), fmt(self.occlusion), lo, hi)
            if jc.keypoint is not None:
                x0, y0, x1, y1 = keypoint_box(o.shape, jc.keypoint)
                checks.append(Check("keypoint patch covered (fraction smudged)", float(dark[y0:y1, x0:x1].mean()),
                                    lim.max_patch_changed, False, "keep"))
        if self.global_for(jc.camera):
            checks.append(Check("scene structure (luminance correlation)", corr(luminance(o), luminance(c)),
                                lim.min_structure, True, "keep"))
        return checks

    def describe(self) -> str:
        parts = []
        for field, label in (("blur", "blur"), ("noise", "noise"), ("haze", "haze"), ("occlusion", "occlusion")):
            v = getattr(self, field)
            if v:
                parts.append(f"{label} {fmt(v)}")
        if self.exposure != 1.0:
            parts.append(f"exposure x{fmt(self.exposure)}")
        return f"camera({', '.join(parts)})"

    def prompt(self, camera: str) -> str:
        bits = []
        if self.blur:
            bits.append("make the image out of focus")
        if self.noise:
            bits.append("add strong sensor noise")
        if self.exposure != 1.0:
            bits.append("over-expose the image" if self.exposure > 1 else "under-expose the image")
        if self.haze:
            bits.append("add a thick fog")
        if self.occlusion:
            bits.append("add a dark smudge on the lens in one corner")
        return ("Modify the image as a camera would: " + ", ".join(bits) +
                ", keeping the scene's composition and every object in place.")
