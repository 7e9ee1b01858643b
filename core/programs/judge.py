"""Judge one candidate against a program: every op's checks, in the frame its geometric op aligns.

Order: the geometric op (if any) is estimated first and replaces the original by the aligned one;
then the ops that add objects (their new-object masks are excluded from the others' measurements);
then the rest in program order. Each check carries its op's index.

Score of a passing candidate (documented, higher is better): ``0.5 * change + 0.5 * keep``, where
``change`` is the *weakest* op's main change metric over its threshold (capped at 3, divided by 3;
for a one-op program: that op's), and ``keep`` is 1 minus the worst preservation metric over its
limit (clipped to [0, 1]). A combination is only as realised as its weakest part.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from .base import Check, JudgeContext, Program, warp_mat
from .relight import mae


def judge_candidate(program: Program, original: np.ndarray, candidate: np.ndarray, camera: str,
                    keypoint: tuple[float, float] | None, mat: Any, limits: Any, table: dict) -> list[Check]:
    """The checks of ``program`` (already restricted to ``camera``) on one candidate."""
    if not program.ops:
        return [Check("unchanged image (no op for this camera): MAE", mae(original, candidate),
                      limits.max_keep_mae, False, "keep")]
    jc = JudgeContext(original, candidate, camera, keypoint, mat, limits, program)
    out: list[Check] = []
    index = {id(op): i for i, op in enumerate(program.ops)}
    geometric = [op for op in program.ops if op.geometric]
    if geometric:
        op = geometric[0]
        # a light or exposure change in the same program is explained before the geometry is judged
        photometric = any(o.name == "relight" or (o.name == "camera" and o.global_for(camera))
                          for o in program.ops if o is not op)
        est = op.estimate(original, candidate, mat, keypoint, limits, table, photometric=photometric)
        out += _tag(est["checks"], index[id(op)])
        if "original" in est:
            jc.original, jc.keypoint, jc.aligned = est["original"], est["keypoint"], True
            jc.mat = warp_mat(mat, est["warp"]) if mat is not None else None
            jc.cache["aligned_mat_region"] = est["mat_region"]
    rest = [op for op in program.ops if not op.geometric]
    ordered = [op for op in rest if op.name in ("add_object", "add_person")] + \
              [op for op in rest if op.name not in ("add_object", "add_person")]
    for op in ordered:
        out += _tag(op.checks(jc), index[id(op)])
    return out


def _tag(checks: list[Check], i: int) -> list[Check]:
    for c in checks:
        c.op_index = i
    return checks


def ratio(check: Check) -> float:
    """How far past its threshold a change check is (1 = exactly at it; capped at 3)."""
    if check.higher_is_better:
        r = check.value / check.limit if check.limit else 1.0
    else:
        r = check.limit / check.value if check.value > 0 else 3.0
    return float(min(r, 3.0))


def score(checks: list[Check]) -> float:
    """The documented score of a passing candidate (module docstring)."""
    firsts: dict[Any, Check] = {}
    for c in checks:
        if c.role == "change" and c.op_index not in firsts:
            firsts[c.op_index] = c
    change = min((ratio(c) for c in firsts.values()), default=3.0)
    worst = 0.0
    for c in checks:
        if c.role != "keep":
            continue
        if c.higher_is_better:  # a correlation: 1 is perfect, the limit is the worst allowed
            worst = max(worst, (1.0 - c.value) / max(1e-6, 1.0 - c.limit))
        else:
            worst = max(worst, c.value / max(1e-6, c.limit))
    return 0.5 * change / 3.0 + 0.5 * float(np.clip(1.0 - worst, 0.0, 1.0))
