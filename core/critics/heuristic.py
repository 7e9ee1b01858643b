"""The offline default critic: measure that the intended change happened and the rest was kept.

For each candidate it runs the checks of the factor's category (from ``context["factor"]``, or
inferred from the instruction text with the procedural editor's prompt parser), each a measured
number against a threshold; a candidate passes when all its checks pass. Checks per category:

* lighting: chromaticity shift of the lit region (overhead: rows below 55% of H; wrist: all)
  toward the light's colour >= ``min_light_shift``; the region's luminance structure kept
  (correlation >= ``min_structure``); overhead: the top 40% unchanged (MAE <= ``max_keep_mae``);
  the keypoint patch's contrast kept (luminance std ratio >= ``min_contrast``: the target is not
  washed out; a ratio, not a correlation, because the overhead light's seam may cross the patch).
  The boost of the light's dominant channel is reported.
* background: the mat (found in the original) moved toward the target colour in chromaticity
  (``progress`` = 1 - d(candidate, target) / d(original, target) >= ``min_color_progress``) over
  >= ``min_recolored`` of its pixels; outside the mat and the objects on it unchanged; the hue shift
  on the mat is reported.
* distractor / person: a new object (largest connected region of changed pixels) covering
  >= ``min_new_object`` of the image (small objects: a tenth of that); the target keypoint's patch
  not covered (<= ``max_patch_changed`` of it changed); the objects on the mat not occluded; the
  image outside the new object unchanged.
* geometry: a zoom >= ``min_zoom`` estimated by matching zoomed originals (the non-mat pixels)
  that explains the candidate better than no zoom, and the (zoomed) mat recoloured toward target.

Score of a passing candidate (documented, higher is better): ``0.5 * change + 0.5 * keep`` where
``change`` is the main change metric over its threshold, capped at 3 and divided by 3, and
``keep`` is 1 minus the worst preservation metric over its limit (clipped to [0, 1]). The best
passing candidate wins; none passing rejects all. The reasoning lists every measured number.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy import ndimage

from ..factors import Factor, FactorError
from ..editors.colors import chroma, hue_distance, luminance, parse_color, rgb_to_hsv
from ..editors.mat import MatNotFoundError, find_mat, keypoint_box, pink_mask
from .base import Critic, Decision


@dataclass
class Check:
    name: str
    value: float
    limit: float
    higher_is_better: bool
    role: str  # "change" (the intended edit) or "keep" (preservation)

    @property
    def passed(self) -> bool:
        return self.value >= self.limit if self.higher_is_better else self.value <= self.limit

    def to_json(self) -> dict[str, Any]:
        v = float(self.value)
        return {"name": self.name, "value": round(v, 6) if np.isfinite(v) else None, "limit": float(self.limit),
                "op": ">=" if self.higher_is_better else "<=", "passed": bool(self.passed), "role": self.role}

    def text(self) -> str:
        op = ">=" if self.higher_is_better else "<="
        mark = "" if self.passed else " FAIL"
        return f"{self.name} {self.value:.3f} {op} {self.limit:g}{mark}"


class HeuristicCritic(Critic):
    """Offline critic; thresholds are documented in the module docstring."""

    name = "heuristic"

    def __init__(self, min_light_shift: float = 0.05, min_structure: float = 0.5, max_keep_mae: float = 8.0,
                 min_color_progress: float = 0.6, min_recolored: float = 0.8, min_new_object: float = 0.02,
                 max_patch_changed: float = 0.02, max_objects_occluded: float = 0.15, min_zoom: float = 1.04,
                 diff_threshold: int = 35, min_contrast: float = 0.3) -> None:
        self.min_light_shift = min_light_shift  # chromaticity units (r/(r+g+b)); a visible tint is ~0.1
        self.min_structure = min_structure  # luminance correlation: the scene is still recognisable
        self.min_contrast = min_contrast  # the target's patch keeps 30% of its luminance contrast
        self.max_keep_mae = max_keep_mae  # mean abs error (0-255) where nothing should change
        self.min_color_progress = min_color_progress  # 60% of the way from pink to the target colour
        self.min_recolored = min_recolored  # most of the mat, not a patch of it
        self.min_new_object = min_new_object  # 2% of the image ~ a 14x14 object at 96x96
        self.max_patch_changed = max_patch_changed  # the policy must still see its target
        self.max_objects_occluded = max_objects_occluded
        self.min_zoom = min_zoom
        self.diff_threshold = diff_threshold  # per-pixel max channel change that counts as "changed"

    def config(self) -> dict[str, Any]:
        return {"name": self.name, **vars(self)}

    def judge(self, original: np.ndarray, candidates: Sequence[np.ndarray], instruction: str,
              context: dict[str, Any] | None = None) -> Decision:
        context = context or {}
        try:
            factor = _factor(context.get("factor"), instruction)
        except FactorError as exc:
            return Decision(False, None, f"heuristic critic: no factor in the context and {exc}", "critic-failure")
        camera = context.get("camera") or "overhead"
        kp = context.get("keypoint")
        keypoint = (float(kp[0]), float(kp[1])) if kp is not None else None
        orig = np.asarray(original)
        zooms: dict = {}  # (zoom, centre) -> zoomed original, shared by this call's candidates
        if not candidates:
            return Decision(False, None, "heuristic critic: no candidates to judge")
        mat = None
        if factor.category in ("background", "geometry", "distractor", "person"):
            try:
                mat = find_mat(orig, camera)
            except MatNotFoundError as exc:
                if factor.category in ("background", "geometry"):
                    return Decision(False, None, f"heuristic critic: rejected all: {exc}")
        lines, results, table = [], [], []
        for i, cand in enumerate(candidates):
            cand = np.asarray(cand)
            if cand.shape != orig.shape:
                lines.append(f"candidate {i}: FAIL size {cand.shape} != original {orig.shape}")
                results.append((False, -np.inf))
                table.append([Check("candidate size matches the original", 0.0, 1.0, True, "keep").to_json()])
                continue
            checks = self._checks(orig, cand, factor, camera, keypoint, mat, zooms)
            table.append([c.to_json() for c in checks])
            ok = all(c.passed for c in checks)
            score = _score(checks) if ok else -np.inf
            head = f"candidate {i}: {'PASS score ' + format(score, '.3f') if ok else 'FAIL'}"
            lines.append(f"{head} ({'; '.join(c.text() for c in checks)})")
            results.append((ok, score))
        passing = [i for i, (ok, _) in enumerate(results) if ok]
        what = f"{factor.category} ({factor.name}, {camera})"
        if not passing:
            return Decision(False, None, f"heuristic critic, {what}: rejected all {len(candidates)} candidates.\n"
                            + "\n".join(lines), checks=table)
        best = max(passing, key=lambda i: (results[i][1], -i))
        return Decision(True, best, f"heuristic critic, {what}: best candidate {best} "
                        f"(highest score of {len(passing)} passing).\n" + "\n".join(lines), checks=table)

    # -- checks per category ---------------------------------------------------------------------

    def _checks(self, orig, cand, factor, camera, keypoint, mat, zooms) -> list[Check]:
        cat = factor.category
        if cat == "lighting":
            return self._lighting(orig, cand, factor, camera, keypoint)
        if cat == "background":
            return self._background(orig, cand, factor, keypoint, mat)
        if cat == "geometry":
            return self._geometry(orig, cand, factor, keypoint, mat, zooms)
        return self._new_object(orig, cand, factor, keypoint, mat)

    def _lighting(self, orig, cand, factor, camera, keypoint) -> list[Check]:
        h = orig.shape[0]
        color = parse_color(factor.params.get("target_color", "red"))
        lit = slice(int(0.55 * h), h) if camera == "overhead" else slice(0, h)
        o, c = orig[lit].reshape(-1, 3), cand[lit].reshape(-1, 3)
        direction = chroma(np.array(color)) - 1.0 / 3.0
        norm = float(np.linalg.norm(direction))
        delta = chroma(c).mean(0) - chroma(o).mean(0)
        if norm > 0.02:
            shift = float(delta @ direction / norm)
        else:  # white / grey light: brighter, not tinted
            shift = float((luminance(c).mean() - luminance(o).mean()) / 255.0)
        channel = int(np.argmax(color))
        boost = float(c[:, channel].astype(np.float32).mean() / max(1.0, o[:, channel].astype(np.float32).mean()))
        checks = [Check(f"light shift toward {factor.params.get('target_color')} (channel {'RGB'[channel]} x{boost:.2f})",
                        shift, self.min_light_shift, True, "change"),
                  Check("lit-region structure", _corr(luminance(o), luminance(c)), self.min_structure, True, "keep")]
        if camera == "overhead":
            top = slice(0, int(0.40 * h))
            checks.append(Check("top-40% MAE", _mae(orig[top], cand[top]), self.max_keep_mae, False, "keep"))
        if keypoint is not None:
            x0, y0, x1, y1 = keypoint_box(orig.shape, keypoint)
            po, pc = luminance(orig[y0:y1, x0:x1]), luminance(cand[y0:y1, x0:x1])
            if po.std() > 3:  # the target still stands out: its patch's contrast is not washed out
                checks.append(Check("keypoint-patch contrast ratio", float(pc.std() / po.std()),
                                    self.min_contrast, True, "keep"))
        return checks

    def _mat_color(self, orig, cand, region, factor, default) -> list[Check]:
        target = np.array(parse_color(factor.params.get("target_color", default)), np.float32)
        ct, co, cc = chroma(target), chroma(orig[region]), chroma(cand[region])  # (3,), (N, 3), (N, 3)
        d0 = float(np.linalg.norm(co.mean(0) - ct))
        d1 = float(np.linalg.norm(cc.mean(0) - ct))
        progress = 1.0 - d1 / max(d0, 1e-6)
        closer = float((np.linalg.norm(cc - ct, axis=1) < np.linalg.norm(cc - co, axis=1)).mean())
        hue_shift = float(hue_distance(rgb_to_hsv(orig[region].mean(0))[0], rgb_to_hsv(cand[region].mean(0))[0]))
        name = factor.params.get("target_color", default)
        return [Check(f"mat colour progress toward {name} (hue shift {hue_shift:.0f} deg)", progress,
                      self.min_color_progress, True, "change"),
                Check("mat fraction recoloured", closer, self.min_recolored, True, "change")]

    def _background(self, orig, cand, factor, keypoint, mat) -> list[Check]:
        checks = self._mat_color(orig, cand, mat.surface, factor, "blue")
        grown = ndimage.binary_dilation(mat.surface, iterations=1)
        outside = ~ndimage.binary_dilation(mat.extent, iterations=1)
        objects = mat.extent & ~grown
        checks.append(Check("outside-mat MAE", _mae(orig[outside], cand[outside]), self.max_keep_mae, False, "keep"))
        if objects.any():
            checks.append(Check("objects-on-mat MAE", _mae(orig[objects], cand[objects]), 1.5 * self.max_keep_mae, False, "keep"))
        if keypoint is not None:
            x0, y0, x1, y1 = keypoint_box(orig.shape, keypoint)
            keep = ~grown[y0:y1, x0:x1]
            if keep.any():
                checks.append(Check("keypoint-patch (off-mat pixels) MAE",
                                    _mae(orig[y0:y1, x0:x1][keep], cand[y0:y1, x0:x1][keep]),
                                    1.5 * self.max_keep_mae, False, "keep"))
        return checks

    def _geometry(self, orig, cand, factor, keypoint, mat, table) -> list[Check]:
        from ..editors.procedural import zoom_on
        pink = pink_mask(orig)
        h, w = orig.shape[:2]
        errors = {}
        centers = [mat.centroid, (w / 2.0, h / 2.0)]
        pink3 = np.repeat(pink[..., None].astype(np.uint8) * 255, 3, -1)
        def entry(z: float, ci: int):
            key = (round(float(z), 3), ci)
            if key not in table:
                zo, zparams = zoom_on(orig, centers[ci], key[0], keypoint)
                zp, _ = zoom_on(pink3, centers[ci], key[0])
                keep = ~ndimage.binary_dilation(zp[..., 0] > 64, iterations=1)
                table[key] = (zo, zp[..., 0] > 160, zparams, keep) if keep.mean() >= 0.05 else None
            return table[key]

        def score(z: float, ci: int) -> None:
            e = entry(z, ci)
            if e is not None:
                zo, zmask, zparams, keep = e
                errors[(round(float(z), 3), ci)] = (_mae(zo[keep], cand[keep]), zo, zmask, zparams)

        for z in np.arange(1.0, 1.601, 0.05):  # coarse, both centres
            for ci in range(len(centers)):
                score(z, ci)
        if not errors:
            return [Check("zoomed non-mat pixels", 0.0, 1.0, True, "change")]
        (zc, cc) = min(errors, key=lambda k: errors[k][0])
        for z in np.arange(max(1.0, zc - 0.04), zc + 0.041, 0.01):  # fine, around the best
            score(z, cc)
        (z_best, _), (err_best, zo_best, zmat, zparams) = min(errors.items(), key=lambda kv: kv[1][0])
        err_none = min(v[0] for (z, _), v in errors.items() if z == 1.0)
        checks = [Check(f"estimated zoom (match MAE {err_best:.1f} vs {err_none:.1f} unzoomed)", z_best,
                        self.min_zoom, True, "change"),
                  Check("zoomed match MAE", err_best, 1.5 * self.max_keep_mae, False, "keep")]
        region = ndimage.binary_erosion(zmat, iterations=1)
        if region.sum() >= 20:
            checks += self._mat_color(zo_best, cand, region, factor, "pale grey")
        else:
            checks.append(Check("zoomed mat pixels", float(region.sum()), 20, True, "change"))
        if keypoint is not None and "keypoint_after" in zparams:
            kx, ky = zparams["keypoint_after"]
            if 0 <= kx < w and 0 <= ky < h:
                x0, y0, x1, y1 = keypoint_box(orig.shape, (kx, ky))
                keep = ~ndimage.binary_dilation(zmat, iterations=1)[y0:y1, x0:x1]
                if keep.any():
                    checks.append(Check("keypoint-patch (moved by the zoom, off-mat pixels) MAE",
                                        _mae(zo_best[y0:y1, x0:x1][keep], cand[y0:y1, x0:x1][keep]),
                                        2 * self.max_keep_mae, False, "keep"))
            else:
                checks.append(Check("keypoint still in view", 0.0, 1.0, True, "keep"))
        return checks

    def _new_object(self, orig, cand, factor, keypoint, mat) -> list[Check]:
        diff = np.abs(orig.astype(np.int16) - cand.astype(np.int16)).max(-1)
        changed = ndimage.binary_opening(diff > self.diff_threshold, iterations=1)
        labels, count = ndimage.label(changed)
        small = factor.category != "person" and _size(factor) == "small"
        min_area = self.min_new_object / (10.0 if small else 1.0)
        if count:
            sizes = np.bincount(labels.ravel())[1:]
            biggest = int(np.argmax(sizes)) + 1
            area = float(sizes.max()) / changed.size
            obj = labels == biggest
        else:
            area, obj = 0.0, np.zeros(changed.shape, bool)
        name = factor.params.get("target_object") or factor.category
        checks = [Check(f"new {name} area (fraction of image)", area, min_area, True, "change")]
        if obj.any():
            ys, xs = np.nonzero(obj)
            around = np.zeros_like(obj)
            around[max(0, ys.min() - 2): ys.max() + 3, max(0, xs.min() - 2): xs.max() + 3] = True
            rest = ~around
            checks.append(Check("MAE outside the new object", _mae(orig[rest], cand[rest]), self.max_keep_mae, False, "keep"))
        if keypoint is not None:
            x0, y0, x1, y1 = keypoint_box(orig.shape, keypoint)
            patch = changed[y0:y1, x0:x1]  # opened: a 1-pixel halo of a nearby edit is not a cover
            checks.append(Check("keypoint patch covered (fraction changed)", float(patch.mean()),
                                self.max_patch_changed, False, "keep"))
        if mat is not None and mat.objects.any():
            occluded = float((diff[mat.objects] > self.diff_threshold).mean())
            checks.append(Check("objects on the mat occluded (fraction)", occluded, self.max_objects_occluded, False, "keep"))
        return checks


def _factor(raw: Any, instruction: str) -> Factor:
    if isinstance(raw, Factor):
        return raw
    if isinstance(raw, dict):
        return Factor.from_json(raw)
    from ..editors.prompt_parser import interpret_prompt
    return interpret_prompt(instruction)[0]


def _size(factor: Factor) -> str:
    """params.size, else the named object's usual size (as the procedural editor decides it)."""
    if factor.params.get("size"):
        return str(factor.params["size"]).lower()
    from ..editors.sprites import manifest, sprite_for
    return manifest()[sprite_for(factor.params.get("target_object"), factor.category)]["size"]


def _score(checks: list[Check]) -> float:
    change = [c for c in checks if c.role == "change"][0]
    ratio = change.value / change.limit if change.limit else 1.0
    keeps = [c for c in checks if c.role == "keep"]
    worst = 0.0
    for c in keeps:
        if c.higher_is_better:  # a correlation: 1 is perfect, the limit is the worst allowed
            worst = max(worst, (1.0 - c.value) / max(1e-6, 1.0 - c.limit))
        else:
            worst = max(worst, c.value / max(1e-6, c.limit))
    return 0.5 * min(ratio, 3.0) / 3.0 + 0.5 * float(np.clip(1.0 - worst, 0.0, 1.0))


def _mae(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0:
        return 0.0
    return float(np.abs(a.astype(np.float32) - b.astype(np.float32)).mean())


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.ravel().astype(np.float64), b.ravel().astype(np.float64)
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum() / den) if den > 0 else 1.0
