"""Reviewing by hand you can trust, in a real browser (Debian's Chromium through Playwright).

Reproduces what broke trust (issue 27) and checks it holds now:

- a queue filtered to one factor opens at its top ("1 of 12"), not at its old position clamped;
- three decisions on one item (Reject, Keep candidate 2, Accept; the 2nd and 3rd each asked
  "replace?") leave three history entries and one final decision, shown on the item and exported
  with their history; Undo takes the last back;
- the end of a queue says so and disables the decision buttons (keyboard review: ``r`` rejects);
- an edit that failed shows its reason and count on the page (the workbench and the Threshold tab);
- two reviewers in two pages at once: two names, independent positions, shared decisions, and the
  second decision on one item asks before replacing the first.
"""
from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from dash_synthetic import add_factor_edits, make_synthetic_run  # noqa: E402
from test_dash_browser import CHROMIUM, _free_port, launch_chromium, scroll_to  # noqa: E402
from test_dash_browser import _wait as _wait_for  # noqa: E402

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium "
                                 "(apt-get install -y chromium)")]
N_EDIT = 6
T = 60_000  # ms: a page under load (a shared 2-core machine) takes its time


def _wait(pred, timeout=60.0):
    return _wait_for(pred, timeout)


FAILURE = "no place for a {w}x{h} sprite at the left that leaves the target keypoint visible"


@pytest.fixture
def served(tmp_path):
    """A synthetic run with a factor whose edits failed on half its observations, served on a free port."""
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    store = make_synthetic_run(tmp_path / "run", n_nom=20, n_val=20, n_edit=N_EDIT)
    obs = store.observation_ids("edit")
    add_factor_edits(store, np.random.default_rng(1), "mug_left", "distractor", obs[:3])
    for i, o in enumerate(obs[3:]):  # what the object program raised for these: recorded by the edit stage
        for cam in ("overhead", "wrist"):
            store.record_edit_failure(f"k{i}{cam}", o, "mug_left", cam, FAILURE.format(w=30 + i, h=50 + i))
    model = DashboardModel(store, audit=False)
    app = DashboardApp(model, host="127.0.0.1", port=_free_port()).start()
    try:
        yield app, model, store
    finally:
        app.stop()
        store.close()


def _open(browser, url: str, reviewer: str | None = None):
    """A page of its own (a new browser context: its own cookies and storage, as a second person's
    browser) on the dashboard's Queue tab, as ``reviewer``."""
    page = browser.new_context(viewport={"width": 1600, "height": 1200}).new_page()
    page.goto(url)
    page.get_by_text("quantile level").first.wait_for(timeout=180_000)
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():
        close.first.click()
    page.get_by_role("tab", name="Queue").click()
    if reviewer is not None:
        box = page.locator("xpath=//*[normalize-space(text())='Reviewer']/following::input[1]").first
        box.fill(reviewer)
        box.press("Enter")
    return page


def _session(model, reviewer: str):
    def sessions():
        return list(model.sessions.values())  # a copy: the server adds and drops them meanwhile

    assert _wait(lambda: any(s.reviewer == reviewer for s in sessions())), [s.reviewer for s in sessions()]
    return next(s for s in sessions() if s.reviewer == reviewer)


def _head(page) -> str:
    return page.locator(".rbw-head").first.inner_text()


def _choose(page, label: str, option: str) -> None:
    """Pick ``option`` in the Queue tab's dropdown ``label`` (viser's Mantine select)."""
    box = page.locator(f"xpath=//*[normalize-space(text())='{label}']/following::input[1]").first
    box.click()
    page.get_by_role("option", name=option, exact=True).first.click()


def test_decisions_are_never_lost_and_failures_are_shown(served, screenshots_dir):
    from playwright.sync_api import sync_playwright

    app, model, store = served
    with sync_playwright() as p:
        browser = launch_chromium(p)
        page = _open(browser, app.url, "tester")
        s = _session(model, "tester")

        # (1) a queue filtered to one factor opens at its top, not at the old position clamped
        page.get_by_role("button", name="Skip ▶").click()
        page.get_by_role("button", name="Skip ▶").click()
        assert _wait(lambda: s.review.position == 2)
        _choose(page, "Factor", "laptop")
        n = 2 * N_EDIT
        assert _wait(lambda: s.review.factor == "laptop" and s.review.position == 0)
        page.get_by_text(re.compile(f"^1 of {n}$")).first.wait_for(timeout=T)
        assert "factor laptop" in _head(page)

        # three decisions on one item: Reject, Keep candidate 2 (asks), Accept (asks)
        item = s.review.current
        page.get_by_role("button", name="Reject", exact=True).click()
        assert _wait(lambda: s.review.current != item)
        page.get_by_role("button", name="◀ Back").click()
        assert _wait(lambda: s.review.current == item)
        page.get_by_role("button", name="candidate 2", exact=True).click()
        page.get_by_text("already has a human decision", exact=False).first.wait_for(timeout=T)
        assert len(store.history(item.obs_id, item.factor, item.camera)) == 1  # nothing replaced before "replace"
        page.get_by_role("button", name="Replace it").click()
        assert _wait(lambda: len(store.history(item.obs_id, item.factor, item.camera)) == 2)
        page.get_by_role("button", name="◀ Back").click()
        assert _wait(lambda: s.review.current == item)
        page.get_by_role("button", name="Accept", exact=True).click()
        page.get_by_text("already has a human decision", exact=False).first.wait_for(timeout=T)
        page.get_by_role("button", name="Replace it").click()
        assert _wait(lambda: len(store.history(item.obs_id, item.factor, item.camera)) == 3)
        hist = store.history(item.obs_id, item.factor, item.camera)
        assert [h["action"] for h in hist] == ["reject", "choose", "accept"]
        assert [h["reviewer"] for h in hist] == ["tester"] * 3
        assert [(h["previous"] or {}).get("source") for h in hist] == ["critic", "human", "human"]
        row = store.override_record(item.obs_id, item.factor, item.camera)
        assert row["accepted"] and row["best"] == 2  # one final decision

        # the history on the item
        page.get_by_role("button", name="◀ Back").click()
        page.get_by_text("History (3 decisions)").first.wait_for(timeout=T)
        table = page.locator("table.rbw-hist").first.inner_text()
        assert table.count("tester") == 3 and "reject" in table and "choose" in table
        scroll_to(page.locator("table.rbw-hist").first)
        page.screenshot(path=str(screenshots_dir / "trust-1-history.png"))

        # exported with its history
        page.get_by_role("button", name="Export decisions (JSON + CSV)").click()
        page.get_by_text("Exported 1 human decision(s)", exact=False).first.wait_for(timeout=T)
        [rec] = json.loads((store.root / "decisions.json").read_text())["decisions"]
        assert (rec["obs_id"], rec["accepted"], rec["best"]) == (item.obs_id, True, 2)
        assert [h["action"] for h in rec["history"]] == ["reject", "choose", "accept"]
        csv_text = (store.root / "decisions.csv").read_text()
        assert "tester reject" in csv_text and "tester choose" in csv_text and "(was: human keep 2)" in csv_text

        # Undo (Ctrl+Z) takes the last decision back: candidate 2 holds again, recorded as an undo
        page.locator(".rbw-head").first.click()
        page.keyboard.press("Control+z")
        assert _wait(lambda: len(store.history(item.obs_id, item.factor, item.camera)) == 4)
        assert store.history(item.obs_id, item.factor, item.camera)[-1]["action"] == "undo"
        assert store.override_record(item.obs_id, item.factor, item.camera)["best"] == 2

        # the end of a queue says so, and the decision buttons are disabled (keyboard review: r rejects)
        _choose(page, "Factor", "mat_blue")
        _choose(page, "Camera", "wrist")
        assert _wait(lambda: s.review.factor == "mat_blue" and s.review.filters.camera == "wrist")
        page.get_by_text(re.compile(f"^1 of {N_EDIT}$")).first.wait_for(timeout=T)
        for i in range(N_EDIT):
            assert _wait(lambda i=i: s.review.position == i or s.at_end)
            page.locator(".rbw-head").first.click()
            page.keyboard.press("r")
            assert _wait(lambda i=i: len(store.overrides(factor="mat_blue", camera="wrist")) == i + 1)
        page.get_by_text("End of this queue", exact=False).first.wait_for(timeout=T)
        assert page.get_by_role("button", name="Accept", exact=True).is_disabled()
        assert page.get_by_role("button", name="Reject", exact=True).is_disabled()
        page.keyboard.press("r")  # nothing more is decided here
        time.sleep(1.0)
        assert len(store.overrides(factor="mat_blue", camera="wrist")) == N_EDIT
        page.screenshot(path=str(screenshots_dir / "trust-2-end-of-queue.png"))

        # (2) edit failures: their reason and count, on the item and in the Threshold tab
        _choose(page, "Factor", "mug_left")
        assert _wait(lambda: s.review.factor == "mug_left")
        page.get_by_text("overhead edits of this factor: 3 kept", exact=False).first.wait_for(timeout=T)
        fates = page.locator(".rbw-fates").first.inner_text()
        assert "3 kept" in fates and "3 edit failed" in fates and "no place for a #x# sprite at the left" in fates
        assert "×3" in fates
        page.get_by_role("tab", name="Threshold").click()
        row = page.locator("tr", has=page.locator("td:text-is('mug_left')")).first.inner_text()
        assert "3" in row and "no place for a #x# sprite at the left" in row and "×3" in row
        page.screenshot(path=str(screenshots_dir / "trust-3-failures.png"))
        browser.close()
    assert not app.render_errors, app.render_errors


def test_two_reviewers_at_once(served, screenshots_dir):
    from playwright.sync_api import sync_playwright

    app, model, store = served
    with sync_playwright() as p:
        browser = launch_chromium(p)  # one browser, two people: a context each
        alice = _open(browser, app.url, "alice")
        bob = _open(browser, app.url, "bob")
        sa, sb = _session(model, "alice"), _session(model, "bob")
        assert sa is not sb and len(model.sessions) == 3  # the default one and one per page

        # independent positions and filters
        alice.get_by_role("button", name="Skip ▶").click()
        alice.get_by_role("button", name="Skip ▶").click()
        assert _wait(lambda: sa.review.position == 2) and sb.review.position == 0
        n = len(sb.review.visible)
        alice.get_by_text(re.compile(f"^3 of {n}$")).first.wait_for(timeout=T)
        bob.get_by_text(re.compile(f"^1 of {n}$")).first.wait_for(timeout=T)
        item = sb.review.current

        # alice decides bob's item: it appears on bob's page, with her name
        alice.get_by_role("button", name="◀ Back").click()
        alice.get_by_role("button", name="◀ Back").click()
        assert _wait(lambda: sa.review.current == item)
        alice.get_by_role("button", name="Reject", exact=True).click()
        assert _wait(lambda: store.override_record(item.obs_id, item.factor, item.camera) is not None)
        assert store.override_record(item.obs_id, item.factor, item.camera)["reviewer"] == "alice"
        human = bob.get_by_text("Human: rejected every candidate").first
        human.wait_for(timeout=T)
        assert "alice" in human.locator("xpath=..").inner_text()
        assert sb.review.current == item  # bob's page stayed where it was

        # bob sees her decision before replacing it
        bob.get_by_role("button", name="Accept", exact=True).click()
        bob.get_by_text("already has a human decision", exact=False).first.wait_for(timeout=T)
        asked = bob.get_by_text("already has a human decision", exact=False).first.locator("xpath=..").inner_text()
        assert "alice chose to reject every candidate" in asked and "Replace it with accept" in asked
        bob.screenshot(path=str(screenshots_dir / "two-reviewers-bob-asked.png"))
        bob.get_by_role("button", name="Replace it").click()
        assert _wait(lambda: store.override_record(item.obs_id, item.factor, item.camera)["reviewer"] == "bob")
        hist = store.history(item.obs_id, item.factor, item.camera)
        assert [(h["reviewer"], h["action"]) for h in hist] == [("alice", "reject"), ("bob", "accept")]
        assert hist[1]["previous"]["reviewer"] == "alice"
        alice.get_by_text("Human: chose candidate", exact=False).first.wait_for(timeout=T)
        assert "bob" in alice.get_by_text("Human: chose candidate", exact=False).first.locator("xpath=..").inner_text()
        alice.context.close()
        bob.context.close()
        browser.close()
    assert _wait(lambda: len(model.sessions) == 1)  # the pages' sessions go with them
    assert not app.render_errors, app.render_errors
