"""The workbench (the observation under review, filling the page) follows the state it shows, read
on a real viser server without a browser: both cameras, the structured verdict from the critic's
checks or its text, the human decision with who and when, the score against τ, the neighbours."""
from __future__ import annotations

import html
import re

import pytest

from dash_app import app_factory, render
from roboart.core.critics.base import Decision
from roboart.dashboard.model import DashboardModel

OWN_IMAGE = re.compile(r'<img class="rbw-img" src="data:image/png;base64,[A-Za-z0-9+/=]+">')


@pytest.fixture
def app_on():
    with app_factory() as make:
        yield make


def _checks(n: int) -> list:
    return [[{"name": "light shift <toward red>", "value": 0.3 - 0.1 * i, "limit": 0.2, "op": ">=",
              "passed": 0.3 - 0.1 * i >= 0.2, "role": "change"},
             {"name": "top-40% MAE", "value": 4.0, "limit": 12.0, "op": "<=", "passed": True, "role": "keep"}]
            for i in range(n)]


def test_the_workbench_shows_both_cameras_and_the_verdicts(synthetic_run, app_on):
    store = synthetic_run
    m = DashboardModel(store, audit=False)
    it = m.review.current
    # the overhead camera's critic measured its checks; the wrist camera's answered in text
    key = store.latest_edit_key(it.obs_id, it.factor, "overhead")
    n = len(store.candidates(it.obs_id, it.factor, "overhead"))
    store.save_decision("with-checks", key, it.obs_id, it.factor, "overhead",
                        Decision(True, 0, "candidate 0 passes", checks=_checks(n)), {"name": "heuristic"})
    m.reload()
    app = app_on(m)
    view = app.panels["workbench"].gui_view.content
    rest = OWN_IMAGE.sub("", view)
    assert "<img" not in rest and "<script" not in rest  # images only as this process's data URIs
    assert len(OWN_IMAGE.findall(view)) >= 2 * (1 + 1 + n)  # per camera: original, kept edit, candidates
    for cam in ("overhead", "wrist"):
        assert f"{cam} · original" in view and f"{cam}: verdict" in view
    assert f"deciding the <strong>{it.camera}</strong> edit" in view
    # one table per candidate, one row per check: value, limit, pass / fail; outside text escaped
    assert view.count('<table class="rbw-t">') == n
    assert html.escape("light shift <toward red>") in view and "light shift <toward" not in view
    assert "candidate 0: <span class=\"rbw-pass\">passes</span> · the critic's choice" in view
    assert '<td class="num">&lt;= 12.000</td>' in view and ">FAIL<" in view
    wrist = store.critic_decision(it.obs_id, it.factor, "wrist")
    assert f'<div class="rbw-reason">{html.escape(wrist.reasoning)}</div>' in view  # the text critic's words
    assert "Human: not reviewed yet." in view
    # the score against tau for every policy, and the nominal neighbours (after the kNN search)
    for name, th in m.thresholds.items():
        s = th.data.score(it.factor, it.obs_id)
        assert (f"{name} (shown)" if name == m.current_policy else f"{name}:") in view
        assert s is None or f"{s:.4g}" in view
    assert "Nearest S_nom (hybrid, k = 3), cosine distance" in view and "computing…" not in view

    # a human decision: who and when, beside the critic's; the queue's texts follow
    m.reviewer = "bob <b>"
    m.override("reject")
    render(app)
    view = app.panels["workbench"].gui_view.content
    assert "Human: rejected every candidate</span> — bob &lt;b&gt;, 20" in view and " UTC" in view
    assert "Reviewed **1 of" in app.panels["review"].gui_progress.content
    assert "**HUMAN override** discards the edit" in app.panels["review"].gui_decision.content


def test_a_schema_1_run_shows_the_critics_text_and_an_empty_queue_says_so(synthetic_run, app_on):
    m = DashboardModel(synthetic_run, audit=False)
    app = app_on(m)
    it = m.review.current
    assert "rbw-reason" in app.panels["workbench"].gui_view.content  # no checks stored: the reasoning
    assert synthetic_run.critic_decision(it.obs_id, it.factor, it.camera).checks is None
    m.review.set_filters(status="reviewed")  # nobody reviewed anything yet
    m.dirty.mark("review", "workbench")
    render(app)
    assert "Nothing to review in this queue" in app.panels["workbench"].gui_view.content
    assert app.panels["review"].gui_progress.content == "Reviewed **0 of 0** in this queue (120 in the run)"


def test_the_factors_text_follows_the_slider(synthetic_run, app_on):
    """A stale text found on the way: the Factors tab's predicted success did not move with R_nom."""
    m = DashboardModel(synthetic_run, audit=False)
    app = app_on(m)
    panel = app.panels["factors"]
    name = panel.gui_factor.value
    before = panel.gui_info.content
    m.set_r_nom(0.3)
    render(app)
    fp = m.threshold.predictions.factors[name]
    assert f"predicted success **{fp.predicted_success:.2f}**" in panel.gui_info.content
    assert panel.gui_info.content != before or fp.predicted_success == pytest.approx(0)


def test_the_page_is_served_while_the_run_is_read(synthetic_run, monkeypatch):
    """`roboart dashboard`: the server answers first (a 'loading' line), the panels come with the
    model; a model that cannot be made stops the server and the error is raised."""
    import socket
    import urllib.request

    import roboart.dashboard.app as app_mod

    started = []
    real = app_mod.DashboardApp.__init__

    def init(self, model, *a, **kw):
        real(self, model, *a, **kw)
        assert (model is None) == (self._loading is not None)  # "loading the run…" until attach()
        started.append(self)

    monkeypatch.setattr(app_mod.DashboardApp, "__init__", init)

    def make():
        assert urllib.request.urlopen(started[-1].url, timeout=10).status == 200  # served before the model
        return DashboardModel(synthetic_run, audit=False)

    app = app_mod.serve(make, host="127.0.0.1", port=0, block=False)
    try:
        assert app.model is not None and app._loading is None and app.model.review.all_items
        assert "workbench" in app.panels
    finally:
        app.stop()

    def broken():
        raise RuntimeError("cannot read the run")

    with pytest.raises(RuntimeError, match="cannot read the run"):
        app_mod.serve(broken, host="127.0.0.1", port=0, block=False)
    with socket.socket() as s:  # the failed start's server is gone: its port is free again
        s.bind(("127.0.0.1", started[-1].server.get_port()))
