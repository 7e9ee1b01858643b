"""The checks on editor and critic output (core/stages/edit.py, core/stages/fused.py).

An editor's candidates must be a non-empty list of same-shape uint8 images with JSON-able
parameters (else the edit fails, counted and retried next run); a critic's answer that is not a
well-formed ``Decision`` becomes a ``critic-failure`` decision.
"""
from __future__ import annotations

import json
from typing import Any

import numpy as np

from ..cachekeys import canonical_json
from ..critics.base import Decision
from ..editors.base import Candidate
from . import PipelineError


def check_candidates(out: Any, image: np.ndarray, where: str) -> list[Candidate]:
    if not isinstance(out, (list, tuple)) or not out:
        raise PipelineError(f"{where}: must return a non-empty list of Candidate, got {type(out).__name__}")
    cands = []
    for j, c in enumerate(out):
        img = getattr(c, "image", None)
        if not isinstance(img, np.ndarray) or img.shape != image.shape or img.dtype != np.uint8:
            shape = getattr(img, "shape", None)
            raise PipelineError(f"{where}: candidate {j} must be a {image.shape} uint8 image, got "
                                f"{type(img).__name__} {shape} {getattr(img, 'dtype', '')}")
        params = getattr(c, "params", {}) or {}
        try:
            json.loads(canonical_json(params))
        except TypeError as exc:
            raise PipelineError(f"{where}: candidate {j} params are not JSON-serialisable ({exc})") from None
        cands.append(Candidate(img, dict(params)))
    return cands


def check_decision(d: Any, n: int) -> Decision:
    if not isinstance(d, Decision):
        return Decision(False, None, f"malformed critic answer: {type(d).__name__} instead of a Decision",
                        "critic-failure")
    if d.source == "critic-failure":
        return d
    if not isinstance(d.accepted, (bool, np.bool_)):
        return Decision(False, None, f"malformed critic answer: accepted={d.accepted!r}", "critic-failure")
    if d.accepted:
        if isinstance(d.best, bool) or not isinstance(d.best, (int, np.integer)) or not 0 <= int(d.best) < n:
            return Decision(False, None, f"malformed critic answer: best={d.best!r} for {n} candidates "
                                         f"({d.reasoning})", "critic-failure")
        return Decision(True, int(d.best), str(d.reasoning), "critic", _checks(d.checks, n))
    return Decision(False, None, str(d.reasoning), "critic", _checks(d.checks, n))


def _checks(checks: Any, n: int) -> list[list[dict]] | None:
    """A critic's structured checks, kept when well formed (one JSON-able list per candidate)."""
    if not isinstance(checks, list) or len(checks) != n or not all(isinstance(c, list) for c in checks):
        return None
    try:
        return json.loads(canonical_json(checks))
    except (TypeError, ValueError):
        return None
