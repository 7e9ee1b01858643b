"""The offline default critic: measure that the intended change happened and the rest was kept.

The factor (``context["factor"]``, or inferred from the instruction text by the prompt parser) is
an edit program (``core/programs/``); each op lists its own checks, each a measured number against
a threshold of this critic, and a candidate passes when all checks of all ops pass
(``programs/judge.py`` orders them: a geometric op is estimated first and the other ops are judged
in its aligned frame). The checks per op:

Where an op asks an amount, its check is two-sided: the measured amount within ``amount_tolerance``
(50%) of the asked change, each side, e.g. "dim" x0.5 passes for a measured brightness ratio in
[0.35, 0.71] (half the log change either way) and fails at 0.3 or 0.8; a zoom of 1.027 (a table
raised 2 cm) passes for an estimated 1.014-1.041 and fails for 1.0 (not realised) or 1.1. Each
such check is two rows (at least / at most) whose label says what was asked and what was measured.

* ``relight``: chromaticity shift of the lit region (overhead, region auto: rows below 55% of H;
  wrist: all) toward the light's colour (or colour temperature) >= ``min_light_shift``; for an
  intensity, the brightness ratio within the tolerance of the asked one (a brighter light: from a
  quarter of the asked gain, as its tone curve compresses highlights, to the gain + 50%); the region's luminance
  structure kept (correlation >= ``min_structure``); where the light must not reach (overhead top
  40%) unchanged (MAE <= ``max_keep_mae``); the keypoint patch's contrast kept (luminance std ratio
  >= ``min_contrast`` x the asked intensity, when dimmer: the target is not washed out).
* ``resurface``: the surface (found in the original) moved toward the target colour in
  chromaticity (``progress`` = 1 - d(candidate, target) / d(original, target) >=
  ``min_color_progress``) over >= ``min_recolored`` of its pixels; a pattern: its two colours
  cover >= 60% of the surface, the rarer >= 10%; outside the surface and the objects on the mat
  unchanged.
* ``add_object`` / ``add_person``: each op its own new objects: the connected regions of changed
  pixels (under a light change in the same program, of pixels a per-band affine colour fit cannot
  explain) are shared out among the program's add ops, people and large objects taking the largest
  first; each op's blob covers >= ``min_new_object`` of the image (small objects: a tenth of that);
  for a count N, between N/2 (touching copies merge) and N such blobs, and no further blob of their
  size where nothing else changes; the target keypoint's patch not covered (<= ``max_patch_changed`` of it changed); the
  objects on the mat not occluded; the image outside the new objects unchanged.
* ``geometry``: the transform (zoom in or out, shift, rotation) estimated by matching transformed
  originals over the non-mat pixels (after a per-band colour fit when a light or exposure change is
  in the same program: the light is explained before the geometry is judged); the estimated zoom,
  shift and rotation each within the tolerance of the asked one (the zoom at least +-0.01, the
  search's step; a shift +-1.5 px, a rotation +-1.5 deg); the match error <= 1.5 x ``max_keep_mae``.
* ``camera``: a sharpness (Laplacian variance) drop for blur, added high-frequency noise (within
  the tolerance of the asked std), the brightness ratio for exposure (two-sided, as a light's
  intensity), a contrast drop for haze, a smudged area for an occlusion (between half and twice the
  asked fraction); the scene's luminance structure kept.

Score of a passing candidate (documented in ``programs/judge.py``, higher is better):
``0.5 * change + 0.5 * keep`` where ``change`` is the weakest op's main change metric over its
threshold, capped at 3 and divided by 3, and ``keep`` is 1 minus the worst preservation metric over
its limit (clipped to [0, 1]). The best passing candidate wins; none passing rejects all. The
reasoning lists every measured number; ``Decision.checks`` holds them as rows.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..factors import Factor, FactorError
from ..editors.mat import MatNotFoundError, find_mat
from ..programs import Check
from ..programs.judge import judge_candidate, score as program_score
from .base import Critic, Decision

__all__ = ["HeuristicCritic", "Check"]


class HeuristicCritic(Critic):
    """Offline critic; thresholds are documented in the module docstring."""

    name = "heuristic"

    def __init__(self, min_light_shift: float = 0.05, min_structure: float = 0.5, max_keep_mae: float = 8.0,
                 min_color_progress: float = 0.6, min_recolored: float = 0.8, min_new_object: float = 0.02,
                 max_patch_changed: float = 0.02, max_objects_occluded: float = 0.15,
                 amount_tolerance: float = 0.5, diff_threshold: int = 35, min_contrast: float = 0.3) -> None:
        self.min_light_shift = min_light_shift  # chromaticity units (r/(r+g+b)); a visible tint is ~0.1
        self.min_structure = min_structure  # luminance correlation: the scene is still recognisable
        self.min_contrast = min_contrast  # the target's patch keeps 30% of its luminance contrast
        self.max_keep_mae = max_keep_mae  # mean abs error (0-255) where nothing should change
        self.min_color_progress = min_color_progress  # 60% of the way from pink to the target colour
        self.min_recolored = min_recolored  # most of the mat, not a patch of it
        self.min_new_object = min_new_object  # 2% of the image ~ a 14x14 object at 96x96
        self.max_patch_changed = max_patch_changed  # the policy must still see its target
        self.max_objects_occluded = max_objects_occluded
        # an asked amount (a zoom's or shift's change, a rotation, log intensity, exposure, blur) must be
        # realised within +-50% of the asked change: the editor's own jitter is +-15% (+-8% for a light),
        # and half the change is what tells "a little" from "not at all" (a zoom of 1.03 from 1.0)
        self.amount_tolerance = amount_tolerance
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
        zooms: dict = {}  # transform -> transformed original, shared by this call's candidates
        if not candidates:
            return Decision(False, None, "heuristic critic: no candidates to judge")
        try:
            program = factor.program.for_camera(camera)
        except FactorError as exc:
            return Decision(False, None, f"heuristic critic: {exc}", "critic-failure")
        mat = None
        needs_mat = [op for op in program.ops if op.name == "resurface" or (op.geometric and op.center == "table")]
        if any(op.name in ("resurface", "geometry", "add_object", "add_person") for op in program.ops):
            try:
                mat = find_mat(orig, camera)
            except MatNotFoundError as exc:
                if needs_mat:
                    return Decision(False, None, f"heuristic critic: rejected all: {exc}")
        lines, results, table = [], [], []
        for i, cand in enumerate(candidates):
            cand = np.asarray(cand)
            if cand.shape != orig.shape:
                lines.append(f"candidate {i}: FAIL size {cand.shape} != original {orig.shape}")
                results.append((False, -np.inf))
                table.append([Check("candidate size matches the original", 0.0, 1.0, True, "keep").to_json()])
                continue
            checks = judge_candidate(program, orig, cand, camera, keypoint, mat, self, zooms)
            table.append([c.to_json() for c in checks])
            ok = all(c.passed for c in checks)
            score = program_score(checks) if ok else -np.inf
            head = f"candidate {i}: {'PASS score ' + format(score, '.3f') if ok else 'FAIL'}"
            lines.append(f"{head} ({'; '.join(c.text() for c in checks)})")
            results.append((ok, score))
        passing = [i for i, (ok, _) in enumerate(results) if ok]
        what = f"{program.describe()} ({factor.name}, {camera})"
        if not passing:
            return Decision(False, None, f"heuristic critic, {what}: rejected all {len(candidates)} candidates.\n"
                            + "\n".join(lines), checks=table)
        best = max(passing, key=lambda i: (results[i][1], -i))
        return Decision(True, best, f"heuristic critic, {what}: best candidate {best} "
                        f"(highest score of {len(passing)} passing).\n" + "\n".join(lines), checks=table)


def _factor(raw: Any, instruction: str) -> Factor:
    if isinstance(raw, Factor):
        return raw
    if isinstance(raw, dict):
        return Factor.from_json(raw)
    from ..editors.prompt_parser import interpret_prompt
    return interpret_prompt(instruction)[0]
