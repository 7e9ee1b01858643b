"""The review queue: the impact order (dashboard/queue.py) as plain functions, and the queue the
model builds from it: filters, progress, one-click decisions that move on, a stable order."""
from __future__ import annotations

import math

import pytest

from roboart.dashboard.queue import (MARGIN_SCALE, WEIGHTS, Signals, candidate_slack, check_slack, critic_margin,
                                     impact, order_by_impact, terms)
from roboart.dashboard.review import ReviewItem


def _check(value, limit, op=">=", passed=True):
    return {"name": "c", "value": value, "limit": limit, "op": op, "passed": passed, "role": "change"}


def test_check_slack_is_relative_to_the_limit_and_negative_when_failed():
    assert check_slack(_check(0.3, 0.2)) == pytest.approx(0.5)
    assert check_slack(_check(0.1, 0.2)) == pytest.approx(-0.5)
    assert check_slack(_check(9.0, 12.0, "<=")) == pytest.approx(0.25)
    assert check_slack(_check(None, 1.0)) == -1.0  # not measurable: failed
    assert candidate_slack([_check(0.3, 0.2), _check(11.0, 12.0, "<=")]) == pytest.approx(1 / 12)
    assert candidate_slack([]) is None


def test_critic_margin_from_checks():
    passes_well = [_check(0.4, 0.2)]          # slack 1.0
    passes_barely = [_check(0.21, 0.2)]       # slack 0.05
    fails_barely = [_check(0.19, 0.2, passed=False)]  # slack -0.05
    assert critic_margin(None, 0) is None and critic_margin([], None) is None  # a text-only critic
    # accepted: how close the kept candidate came to failing its tightest check
    assert critic_margin([passes_well, fails_barely], 0) == pytest.approx(1.0)
    assert critic_margin([passes_barely, fails_barely], 0) == pytest.approx(0.05)
    assert critic_margin([passes_well + [_check(9.0, 10.0, "<=")], passes_well], 0) == pytest.approx(0.1)
    # rejected: how far the nearest candidate was from passing
    assert critic_margin([fails_barely, [_check(0.0, 0.2, passed=False)]], None) == pytest.approx(0.05)


def test_impact_terms_and_reason():
    t = terms(Signals(tau_distance=0.0, critic_margin=0.0, policies_disagree=True, interval_width=0.2), max_width=0.4)
    assert t == {"near_tau": 1.0, "small_margin": 1.0, "disagree": 1.0, "wide_interval": 0.5}
    assert terms(Signals(tau_distance=2.0))["near_tau"] == pytest.approx(math.exp(-2.0))
    assert terms(Signals(critic_margin=MARGIN_SCALE))["small_margin"] == pytest.approx(0.5)
    assert terms(Signals()) == {"near_tau": 0.0, "small_margin": 0.0, "disagree": 0.0, "wide_interval": 0.0}
    value, why = impact(Signals(tau_distance=0.1, critic_margin=5.0), max_width=1.0)
    assert value == pytest.approx(math.exp(-0.1) + 1 / (1 + 50)) and why == "score near τ"
    assert impact(Signals(policies_disagree=True))[1] == "policies disagree"
    assert impact(Signals()) == (0.0, "")
    assert WEIGHTS["wide_interval"] < WEIGHTS["near_tau"]


def test_order_by_impact_puts_the_undecided_and_weighty_first_and_keeps_ties_in_run_order():
    a, b, c, d, e = "abcde"
    signals = {a: Signals(tau_distance=3.0),                 # far from tau
               b: Signals(tau_distance=0.0),                 # on tau
               c: Signals(tau_distance=0.0, reviewed=True),  # on tau, but decided by a human already
               d: Signals(policies_disagree=True, tau_distance=3.0),
               e: Signals(tau_distance=3.0)}                 # ties with a: after it
    got = order_by_impact([a, b, c, d, e], signals)
    assert [it for it, _v, _w in got] == [d, b, a, e, c]
    assert got[0][2] == "policies disagree" and got[1][2] == "score near τ"
    assert [it for it, _v, _w in order_by_impact([a, e], {})] == [a, e]  # no signals: the run's order


def test_the_models_queue_filters_counts_and_moves_on(synthetic_run):
    from roboart.dashboard.model import DashboardModel

    m = DashboardModel(synthetic_run, audit=False)
    rv = m.review
    assert rv.order == "impact" and rv.position == 0
    values = [v for _it, v, _w in rv.ranked]
    assert values == sorted(values, reverse=True)  # nothing decided yet: highest impact first
    assert rv.progress() == (0, len(rv.all_items))
    first, second = rv.visible[0], rv.visible[1]
    m.reviewer = "alice"
    m.override("reject", advance=True)  # one click: stored, then the next item
    assert rv.current == second and (m.selection.obs_id, m.selection.factor) == (second.obs_id, second.factor)
    row = synthetic_run.override_record(first.obs_id, first.factor, first.camera)
    assert not row["accepted"] and row["reviewer"] == "alice"
    assert rv.progress() == (1, len(rv.all_items))
    assert rv.visible[0] == first  # the queue keeps its order while it is worked through
    m.reload()  # (what a background re-score ends with)
    assert m.review.current == second and m.review.visible[0] == first
    m.review.rerank()  # ordered anew: the decided item goes last
    assert m.review.visible[-1] == first
    # filters: camera and status
    m.review.set_filters(camera="wrist")
    assert m.review.visible and {it.camera for it in m.review.visible} == {"wrist"}
    m.review.set_filters(camera=None, status="reviewed")
    assert m.review.visible == [first] and m.review.progress() == (1, 1)
    m.review.set_filters(status="to review")
    assert first not in m.review.visible and len(m.review.visible) == len(m.review.all_items) - 1
    m.review.set_filters(status="discarded")
    assert first in m.review.visible
    with pytest.raises(ValueError):
        m.review.set_filters(status="maybe")
    m.review.set_filters(status="all")
    m.review.set_order("run")
    assert m.review.visible == m.review.all_items
    assert m.review.impact_of(first) == (None, "")


def test_signals_read_every_policy_and_the_critics_checks(synthetic_run):
    from roboart.dashboard.model import DashboardModel

    m = DashboardModel(synthetic_run, audit=False)
    items = m.review.all_items
    sig = m._queue_signals(items, synthetic_run.review_cells())
    th = m.threshold
    name, fd = next((n, f) for n, f in th.data.factors.items() if f.obs_ids)
    obs = fd.obs_ids[0]
    s = sig[ReviewItem(obs, name, "overhead")]
    dists = [abs(t.data.score(name, obs) - t.tau) / float(t.data.val_scores.std()) for t in m.thresholds.values()]
    assert s.tau_distance == pytest.approx(min(dists))
    flags = {t.data.score(name, obs) > t.tau for t in m.thresholds.values()}
    assert s.policies_disagree == (len(flags) > 1)
    assert s.critic_margin is None  # the synthetic critic answers in text only
    widths = [t.predictions.factors[name].ci_high - t.predictions.factors[name].ci_low for t in m.thresholds.values()]
    assert s.interval_width == pytest.approx(max(widths))
    rejected = next(it for it in items if not synthetic_run.effective_decision(it.obs_id, it.factor, it.camera).accepted)
    assert sig[rejected].tau_distance is None  # a discarded edit has no score to lie near tau
