"""The review queue's order: the decisions that can change a prediction most come first.

A reviewer has time for some of the run's (observation, factor, camera) decisions, not all. Each
decision is scored by :func:`impact` from four signals (:class:`Signals`), each mapped to [0, 1]:

- ``near_tau`` — the critic kept the edit and its anomaly score lies close to τ: another candidate,
  or dropping it, flips its flag and moves the factor's anomaly rate. ``exp(-|s - τ| / σ)`` with σ the
  spread (standard deviation) of the nominal validation scores, the closest over the policies.
- ``small_margin`` — the critic's verdict was a close call: the kept candidate barely passed its
  tightest check, or (rejected) the nearest candidate barely failed. ``1 / (1 + margin / 0.1)``
  with the margin of :func:`critic_margin` (relative to each check's limit); 0 for a critic that
  answers in text only (no checks).
- ``disagree`` — the policies disagree about the kept edit (flagged by one, not by another): 1 or 0.
- ``wide_interval`` — the factor's predicted success is uncertain: the widest 95% interval over the
  policies, divided by the widest of all factors in the queue.

``impact = Σ WEIGHTS[term] · term``. :func:`order_by_impact` puts undecided items first (a human
decision already made goes to the end), then by impact, highest first; ties keep the run's order.
Plain functions on plain data: the dashboard's model fills :class:`Signals`, the tests call them.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Hashable, Mapping, Sequence

WEIGHTS: dict[str, float] = {"near_tau": 1.0, "small_margin": 1.0, "disagree": 1.0, "wide_interval": 0.5}
MARGIN_SCALE = 0.1  # a check within 10% of its limit counts as a close call
REASONS = {"near_tau": "score near τ", "small_margin": "close critic call", "disagree": "policies disagree",
           "wide_interval": "wide interval"}


@dataclass(frozen=True)
class Signals:
    """What one review decision's impact is computed from; None = not known (that term is 0)."""

    tau_distance: float | None = None  # min over policies of |score - τ| / σ of the kept edit
    critic_margin: float | None = None  # critic_margin(); None for a text-only critic
    policies_disagree: bool = False  # the kept edit is flagged by one policy and not by another
    interval_width: float | None = None  # widest 95% interval of the factor's predicted success
    reviewed: bool = False  # a human decision on these candidates exists


def terms(sig: Signals, max_width: float = 1.0) -> dict[str, float]:
    """The four terms of :func:`impact`, each in [0, 1]."""
    return {
        "near_tau": 0.0 if sig.tau_distance is None else math.exp(-abs(sig.tau_distance)),
        "small_margin": 0.0 if sig.critic_margin is None else 1.0 / (1.0 + max(sig.critic_margin, 0.0) / MARGIN_SCALE),
        "disagree": 1.0 if sig.policies_disagree else 0.0,
        "wide_interval": 0.0 if not sig.interval_width or max_width <= 0 else min(sig.interval_width / max_width, 1.0),
    }


def impact(sig: Signals, max_width: float = 1.0, weights: Mapping[str, float] = WEIGHTS) -> tuple[float, str]:
    """(impact, the main reason in words) of one decision; the reason names the largest weighted term."""
    t = {k: weights.get(k, 0.0) * v for k, v in terms(sig, max_width).items()}
    top = max(t, key=lambda k: t[k])
    return float(sum(t.values())), (REASONS[top] if t[top] > 0 else "")


def order_by_impact(items: Sequence[Hashable], signals: Mapping[Hashable, Signals],
                    weights: Mapping[str, float] = WEIGHTS) -> list[tuple[Hashable, float, str]]:
    """``items`` as (item, impact, reason), undecided first, then by impact (highest first); ties
    (and items without signals) keep their order in ``items``."""
    widths = [s.interval_width for s in signals.values() if s.interval_width]
    max_width = max(widths) if widths else 1.0
    scored = []
    for pos, it in enumerate(items):
        sig = signals.get(it, Signals())
        value, why = impact(sig, max_width, weights)
        scored.append((sig.reviewed, -value, pos, it, value, why))
    scored.sort(key=lambda r: r[:3])
    return [(it, value, why) for _r, _v, _p, it, value, why in scored]


def check_slack(check: Mapping[str, Any]) -> float:
    """How far a check's measured value lies inside its limit, relative to the limit (negative: failed)."""
    try:
        value, limit = float(check.get("value")), float(check.get("limit"))
    except (TypeError, ValueError):  # not measured (None), or not a number
        return -1.0
    if not (math.isfinite(value) and math.isfinite(limit)):
        return -1.0
    scale = max(abs(limit), 1e-9)
    return (value - limit) / scale if check.get("op", ">=") == ">=" else (limit - value) / scale


def candidate_slack(checks: Sequence[Mapping[str, Any]]) -> float | None:
    """A candidate's slack: that of its tightest check (None: no checks)."""
    return min((check_slack(c) for c in checks), default=None)


def critic_margin(checks: Sequence[Sequence[Mapping[str, Any]]] | None, best: int | None) -> float | None:
    """How close the critic's verdict came to going the other way, from its per-candidate checks
    (``Decision.checks``): accepted (``best`` given), the kept candidate's slack (its tightest check);
    rejected, how far the nearest candidate was from passing. None without checks."""
    if not checks:
        return None
    slack = [candidate_slack(c) for c in checks]
    if best is None or not 0 <= best < len(slack) or slack[best] is None:
        known = [s for s in slack if s is not None]
        return None if not known else abs(max(known))
    return max(0.0, slack[best])
