"""A review session in a real browser (Debian's Chromium through Playwright) on a pipeline run.

Opens the queue, sees both cameras of the observation under review and the structured verdict
(one table per candidate from the critic's checks, the text reasoning of a text-only camera),
overrides two decisions with the one-click buttons (each moves on to the next item), watches the
prediction change once the background re-score is done, exports the decisions and switches to
the map and back. Screenshots of each view go to ``$ROBOART_SCREENSHOTS`` (else the test's
tmp_path), for a person to look at.
"""
from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "core"))
import pipeline_doubles as doubles  # noqa: E402
from test_dash_browser import CHROMIUM, _free_port, _wait, open_dashboard, scroll_to  # noqa: E402

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium "
                                 "(apt-get install -y chromium)")]


class CheckingCritic(doubles.FakeCritic):
    """The fake critic's verdict with measured checks per candidate (overhead), and text only (wrist),
    as a VLM critic answers."""

    name = "checking-critic"

    def judge(self, original, candidates, instruction, context=None):
        from roboart.core.critics.base import Decision

        dec = super().judge(original, candidates, instruction, context)
        if (context or {}).get("camera") != "overhead":
            return dec
        checks = []
        for c in candidates:
            change = float(np.abs(c.astype(int) - original.astype(int)).mean())
            marker = float(abs(int(c[0, 0, 1]) - int(original[0, 0, 1])))
            checks.append([{"name": "mean abs change", "value": change, "limit": 3.0, "op": ">=",
                            "passed": change >= 3.0, "role": "change"},
                           {"name": "marker pixel change", "value": marker, "limit": 0.0, "op": "<=",
                            "passed": marker <= 0.0, "role": "keep"}])
        return Decision(dec.accepted, dec.best, dec.reasoning, dec.source, checks)


def _row(page, factor: str) -> str:
    """The Threshold table's row of ``factor``, as the page shows it."""
    return page.locator("tr", has=page.locator(f"td:text-is('{factor}')")).first.inner_text()


def _dismiss_webgl_notice(page) -> None:
    """Headless Chromium renders WebGL in software, and viser says so in a toast: close it."""
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():
        try:
            close.first.click(timeout=10_000)
        except Exception:  # gone by itself meanwhile (a loaded machine): nothing to close
            pass


def test_a_review_session(tmp_path, screenshots_dir):
    from playwright.sync_api import sync_playwright

    from roboart.core.config import RunConfig
    from roboart.core.critics.base import CRITICS
    from roboart.core.run import Run
    from roboart.core.runstore import RunStore
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    doubles.register_doubles()
    CRITICS.register("checking-critic", CheckingCritic)
    sets = doubles.make_sets(tmp_path / "sets", n_nom=24, n_val=12, size=32)
    two = ('[[policies]]\nname = "toy"\nembedder = "fake-embedder"\nparams = { batch_size = 6 }\n\n'
           '[[policies]]\nname = "toy2"\nembedder = "fake-embedder"\nparams = { batch_size = 6, offset = 0.05 }\n')
    cfg = RunConfig.load(doubles.write_config(tmp_path, sets, critic='name = "checking-critic"', policies=two))
    store = RunStore.open(tmp_path / "run")
    pipe = Run(cfg, store, quiet=True, audit=False)
    pipe.run()
    model = DashboardModel(store, audit=False, job_fn=lambda m, f, p: pipe.run_factor(f, on_progress=p))
    n_items = len(model.review.all_items)
    assert n_items == 12 * 2 * 2 and model.review.order == "impact"
    app = DashboardApp(model, host="127.0.0.1", port=_free_port()).start()
    shots = []

    def shot(page, name):
        time.sleep(0.8)  # the last messages drawn
        path = screenshots_dir / f"review-{len(shots) + 1}-{name}.png"
        page.screenshot(path=str(path))
        shots.append(path)

    try:
        with sync_playwright() as p:
            browser, page = open_dashboard(p, app.url, width=1600, height=1200)
            _dismiss_webgl_notice(page)

            # the queue, and the observation under review: both cameras, the original above the kept edit
            page.get_by_role("tab", name="Queue").click()
            assert _wait(lambda: len(model.sessions) == 2, timeout=60)
            tab = next(s for k, s in model.sessions.items() if k != "local")  # this page's review session
            page.get_by_text(f"Reviewed 0 of {n_items} in this queue").first.wait_for(timeout=60_000)
            for cam in ("overhead", "wrist"):
                page.get_by_text(f"{cam} · original").first.wait_for(timeout=15_000)
                page.get_by_text(re.compile(f"{cam} · kept edit: candidate \\d \\(critic\\)")).first.wait_for()
            page.get_by_text("Nearest S_nom (toy, k = 3)").first.wait_for(timeout=15_000)  # after the kNN search
            box = page.locator("xpath=//*[normalize-space(text())='Reviewer']/following::input[1]").first
            box.fill("tester")
            box.press("Enter")
            assert _wait(lambda: tab.reviewer == "tester")
            shot(page, "observation")

            # the structured verdict: a table per candidate (overhead), the critic's text (wrist)
            verdict = page.get_by_text("overhead: verdict").first
            scroll_to(verdict, "start")
            page.get_by_text("candidate 0: passes", exact=False).first.wait_for()
            assert page.locator("td", has_text="mean abs change").count() >= 3
            assert page.locator("td", has_text="marker pixel change (keep)").count() >= 3
            page.get_by_text("changes the image most", exact=False).first.wait_for()  # wrist: text only
            page.get_by_text("Human: not reviewed yet.").first.wait_for()
            shot(page, "verdict")

            # override 1: reject the first item's edit (one click: stored, then the next item)
            first = tab.review.current
            factor = first.factor
            page.get_by_role("tab", name="Threshold").click()
            kept0 = model.threshold.predictions.factors[factor].n_kept
            assert f"{kept0} / 0" in _row(page, factor)
            page.get_by_role("button", name="Reject", exact=True).click()
            assert _wait(lambda: store.override_record(first.obs_id, first.factor, first.camera) is not None)
            row = store.override_record(first.obs_id, first.factor, first.camera)
            assert not row["accepted"] and row["reviewer"] == "tester"
            assert _wait(lambda: tab.review.current != first)
            # the prediction changes on the page once the factor is re-scored in the background
            assert _wait(lambda: f"{kept0 - 1} / 1" in _row(page, factor), timeout=60), _row(page, factor)
            assert model.threshold.predictions.factors[factor].n_kept == kept0 - 1

            # override 2: keep another candidate of the next item
            second = tab.review.current
            page.get_by_role("button", name="candidate 2", exact=True).click()
            assert _wait(lambda: store.override_record(second.obs_id, second.factor, second.camera) is not None)
            row = store.override_record(second.obs_id, second.factor, second.camera)
            assert row["accepted"] and row["best"] == 2 and row["reviewer"] == "tester"
            assert _wait(lambda: model.jobs.wait(0.1) and tab.review.current not in (first, second), timeout=60)

            # back to it: the human decision, who and when, beside the critic's
            page.get_by_role("tab", name="Queue").click()
            page.get_by_role("button", name="◀ Previous", exact=True).click()
            assert _wait(lambda: tab.review.current == second)
            page.get_by_text("Human: chose candidate 2").first.wait_for(timeout=15_000)
            assert "tester" in page.get_by_text("Human: chose candidate 2").first.locator("xpath=..").inner_text()
            page.get_by_text(f"Reviewed 2 of {n_items} in this queue").first.wait_for(timeout=15_000)
            page.get_by_text(re.compile(f"{second.camera} · kept edit: candidate 2 \\(human\\)")).first.wait_for()
            scroll_to(page.get_by_text("Human: chose candidate 2").first)
            shot(page, "human-decision")

            # export every human decision, for `roboart run --import-decisions`
            page.get_by_role("button", name="Export decisions (JSON + CSV)").click()
            page.get_by_text("Exported 2 human decision(s)", exact=False).first.wait_for(timeout=15_000)
            data = json.loads((store.root / "decisions.json").read_text())
            assert {(d["obs_id"], d["camera"], d["accepted"], d["best"]) for d in data["decisions"]} == {
                (first.obs_id, first.camera, False, None), (second.obs_id, second.camera, True, 2)}
            assert (store.root / "decisions.csv").read_text().count("\n") == 3
            shot(page, "export")

            # the queue's texts follow its state: only the reviewed items
            model.set_queue(tab, status="reviewed")
            page.get_by_text(f"Reviewed 2 of 2 in this queue ({n_items} in the run)").first.wait_for(timeout=15_000)
            # a filtered queue opens at its top (it used to keep the old position, clamped: "2 of 2")
            page.get_by_text("1 of 2 in this queue (by impact", exact=False).first.wait_for(timeout=15_000)

            # a stale text found on the way: the Factors tab's prediction follows the threshold
            page.get_by_role("tab", name="Factors").click()
            name = app.panels["factors"].gui_factor.value
            for r_nom in (0.3, 0.9):
                model.set_r_nom(r_nom)
                fp = model.threshold.predictions.factors[name]
                page.get_by_text(f"predicted success {fp.predicted_success:.2f} for toy ({fp.n_kept} kept",
                                 exact=False).first.wait_for(timeout=15_000)

            # the embedding map is the other view
            page.get_by_role("button", name="Map", exact=True).click()
            assert _wait(lambda: model.view == "map")
            time.sleep(2.0)  # the map's point clouds
            shot(page, "map")
            page.get_by_role("button", name="Review", exact=True).click()
            assert _wait(lambda: model.view == "review")
            browser.close()
        assert not app.render_errors, app.render_errors
    finally:
        app.stop()
        store.close()
    assert len(shots) == 5 and all(s.stat().st_size > 10_000 for s in shots)
    print("\n".join(str(s) for s in shots))
