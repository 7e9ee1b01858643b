"""Review sessions without a browser: history, replace-confirmation, end of queue, undo, per-tab
sessions, a filtered queue at its top, a queue that keeps its place while the run fills in, and
every edit's fate (dashboard/reviewing.py, core/fates.py)."""
from __future__ import annotations

import numpy as np
import pytest

from dash_synthetic import add_factor_edits, make_synthetic_run


@pytest.fixture
def model(tmp_path):
    from roboart.dashboard.model import DashboardModel

    store = make_synthetic_run(tmp_path / "run", n_nom=20, n_val=20, n_edit=5)
    m = DashboardModel(store, audit=False)
    yield m
    store.close()


def test_a_filtered_queue_opens_at_its_top(model):
    rv = model.review
    rv.next(), rv.next(), rv.next()
    assert rv.position == 3
    model.set_queue(factor="laptop")
    assert rv.position == 0 and rv.current == rv.visible[0] and rv.current.factor == "laptop"
    model.move("next")
    model.set_queue(camera="wrist")
    assert rv.position == 0 and all(it.camera == "wrist" and it.factor == "laptop" for it in rv.visible)


def test_replacing_a_human_decision_asks_first_and_every_decision_is_history(model):
    store = model.store
    item = model.review.current
    assert model.override("reject", advance=True) == "done"
    model.move("prev")
    assert model.review.current == item
    assert model.override("choose", 2, advance=True) == "confirm"  # nothing recorded yet
    p = model.session.pending
    assert p is not None and p.existing["accepted"] is False and len(store.history(item.obs_id)) == 1
    model.cancel_pending()
    assert model.session.pending is None and store.override_record(item.obs_id, item.factor, item.camera)["best"] is None
    assert model.override("choose", 2, advance=True) == "confirm"
    assert model.confirm_pending() == "done"
    assert model.review.current != item  # advanced past it, as the one-click buttons do
    hist = store.history(item.obs_id, item.factor, item.camera)
    assert [h["action"] for h in hist] == ["reject", "choose"]
    assert hist[0]["previous"]["source"] == "critic"
    prev = hist[1]["previous"]
    assert (prev["source"], prev["accepted"], prev["best"], prev["reviewer"]) == ("human", False, None, model.reviewer)
    # undo: the reject holds again; undo again: the critic's decision
    assert model.undo() == item and model.review.current == item
    assert store.override_record(item.obs_id, item.factor, item.camera)["accepted"] is False
    assert model.undo() == item
    assert store.override_record(item.obs_id, item.factor, item.camera) is None
    assert store.effective_decision(item.obs_id, item.factor, item.camera).source == "critic"
    assert [h["action"] for h in store.history(item.obs_id, item.factor, item.camera)] == \
        ["reject", "choose", "undo", "undo"]
    assert model.undo() is None and "Nothing to undo" in model.session.note


def test_the_end_of_a_queue_is_the_end(model):
    model.set_queue(factor="laptop", camera="wrist")
    n = len(model.review.visible)
    for _ in range(n):
        assert model.override("reject", advance=True) == "done"
    assert model.session.at_end and model.review.position == n - 1
    with pytest.raises(LookupError, match="end of this queue"):
        model.override("accept", advance=True)
    assert len(model.store.overrides(factor="laptop", camera="wrist")) == n  # the last one not replaced
    model.move("prev")
    assert not model.session.at_end


def test_each_tab_has_its_own_queue_and_name_and_shares_the_decisions(model):
    a, b = model.new_session("tab-1", "alice"), model.new_session("tab-2", "bob")
    assert a.review.current == b.review.current
    model.move("next", a)
    model.set_queue(b, factor="mat_blue")
    assert a.review.position == 1 and a.review.factor is None and b.review.factor == "mat_blue"
    item = b.review.current
    model.move("prev", a)
    a.review.go_to(item.obs_id, item.factor, item.camera)
    assert model.override("reject", session=a) == "done"
    assert model.store.override_record(item.obs_id, item.factor, item.camera)["reviewer"] == "alice"
    assert model.override("accept", session=b) == "confirm" and b.pending.existing["reviewer"] == "alice"
    model.confirm_pending(b)
    hist = model.store.history(item.obs_id, item.factor, item.camera)
    assert [(h["reviewer"], h["action"]) for h in hist] == [("alice", "reject"), ("bob", "accept")]
    model.drop_session("tab-1")
    assert set(model.sessions) == {"local", "tab-2"}


def test_the_queue_keeps_its_place_while_the_run_fills_in(model):
    rv = model.review
    model.move("next"), model.move("next")
    here, pos = rv.current, rv.position
    store = model.store
    add_factor_edits(store, np.random.default_rng(3), "candle", "distractor", store.observation_ids("edit"))
    model.reload()
    assert model.review.current == here and model.review.position == pos
    assert [it.factor for it in model.review.visible[-10:]] == ["candle"] * 10  # new items queue after


def test_every_edits_fate_is_counted_with_its_reason(model):
    from roboart.core.fates import edit_fates
    from roboart.core.report import render_report

    store = model.store
    obs = store.observation_ids("edit")
    add_factor_edits(store, np.random.default_rng(2), "mug", "distractor", obs[:2])
    for i, o in enumerate(obs[2:]):
        store.record_edit_failure(f"k{i}", o, "mug", "overhead", f"no place for a {30 + i}x{50 + i} sprite at the left")
    fates = edit_fates(store)["mug"]
    assert fates["overhead"]["kept"] + fates["overhead"]["rejected_critic"] == 2
    assert fates["overhead"]["edit_failed"] == 3 and fates["wrist"]["edit_failed"] == 0
    assert fates["overhead"].reason_text() == "no place for a #x# sprite at the left ×3"
    report = render_report(store)
    assert "| mug | overhead |" in report and "no place for a #x# sprite at the left ×3" in report
    model.reload()
    assert "edit failed (no place for a #x# sprite at the left ×3)" in model.edit_fates()["mug"]["overhead"].line()


def test_the_view_is_the_review_or_the_map(model):
    model.set_view("map")
    assert model.view == "map"
    with pytest.raises(ValueError, match="unknown view"):
        model.set_view("table")
    model.set_view("review")
    assert model.view == "review"


def test_decision_buttons_are_disabled_where_nothing_can_be_decided(model):
    from dash_app import app_factory, render

    with app_factory() as make:
        app = make(model)
        wb = app.panels["workbench"]
        assert not wb.gui_accept.disabled and wb.gui_choose.visible and wb.gui_choose.label == \
            f"Keep ({model.review.current.camera})"
        model.set_queue(status="reviewed")  # an empty first screen: nobody reviewed anything yet
        render(app)
        assert wb.gui_accept.disabled and wb.gui_reject.disabled and not wb.gui_choose.visible
        model.set_queue(status="all")
        model.override("reject")
        assert model.override("accept") == "confirm"  # a decision waits for "replace?": no other one meanwhile
        render(app)
        assert wb.gui_accept.disabled and wb.gui_confirm.visible and "already has a human decision" in \
            wb.gui_confirm_note.content
        model.cancel_pending()
        render(app)
        assert not wb.gui_accept.disabled and not wb.gui_confirm.visible
        assert "roboart audit" in wb.gui_audit.content and "\\-\\-observation" in wb.gui_audit.content  # Markdown-escaped
