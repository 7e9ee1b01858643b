"""A real browser on the dashboard: Debian's Chromium, headless, driven by Playwright.

Starts the dashboard on a free port on a synthetic run, moves the R_nom slider and sees the
numbers change, opens a second tab that sees the same state, accepts a candidate and finds the
override in the run store. Screenshots go to test-artifacts/.
"""
from __future__ import annotations

import re
import socket
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium "
                                 "(apt-get install -y chromium)")]
TAU = re.compile(r"τ = ([0-9.]+|\+∞)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tau_text(page) -> str:
    el = page.get_by_text("quantile level").first
    m = TAU.search(el.inner_text())
    assert m, el.inner_text()
    return m.group(1)


def _wait(pred, timeout=15.0):
    end = time.time() + timeout
    while time.time() < end:
        if pred():
            return True
        time.sleep(0.1)
    return False


def test_dashboard_in_chromium(synthetic_run, artifacts_dir):
    from playwright.sync_api import sync_playwright

    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    store = synthetic_run
    model = DashboardModel(store, audit=False)
    app = DashboardApp(model, host="127.0.0.1", port=_free_port()).start()
    try:
        assert app.server.get_host() == "127.0.0.1"
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM),
                                        args=["--headless", "--no-sandbox", "--disable-gpu",
                                              "--disable-background-networking"])
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(app.url)
            page.get_by_text("quantile level").first.wait_for(timeout=30_000)
            tau0 = _tau_text(page)
            assert float(tau0) == pytest.approx(model.threshold.tau, abs=1e-4)

            # move the R_nom slider with the keyboard (step 0.01): 0.70 -> 0.85
            slider = page.get_by_role("slider").first
            slider.focus()
            for _ in range(15):
                slider.press("ArrowRight")
            assert _wait(lambda: abs(model.threshold.r_nom - 0.85) < 1e-9), model.threshold.r_nom
            # the page catches up with the server's recomputed tau
            assert _wait(lambda: abs(float(_tau_text(page)) - model.threshold.tau) < 1e-4), _tau_text(page)
            tau1 = _tau_text(page)
            assert float(tau1) > float(tau0)
            assert _wait(lambda: any(r["r_nom"] == 0.85 and r["source"] == "dashboard"
                                     for r in store.thresholds("hybrid")))
            time.sleep(1.5)  # let the figures catch up for the screenshot
            page.screenshot(path=str(artifacts_dir / "dashboard.png"))

            # a second tab sees the same (server-side) state
            page2 = browser.new_page(viewport={"width": 1200, "height": 900})
            page2.goto(app.url)
            page2.get_by_text("quantile level").first.wait_for(timeout=30_000)
            assert _tau_text(page2) == tau1
            page2.close()

            # review: accept the current candidate -> a human override in the run store
            page.get_by_role("tab", name=re.compile("Review")).click()
            page.get_by_text("observation", exact=False).first.wait_for(timeout=10_000)
            item = model.review.current
            assert not store.overrides()
            page.get_by_role("button", name="Accept", exact=True).click()
            assert _wait(lambda: len(store.overrides()) == 1)
            row = store.overrides()[0]
            assert (row["obs_id"], row["factor"], row["camera"]) == (item.obs_id, item.factor, item.camera)
            assert row["accepted"]
            assert store.effective_decision(item.obs_id, item.factor, item.camera).source == "human"
            page.get_by_text("HUMAN override").first.wait_for(timeout=10_000)
            time.sleep(0.5)
            page.screenshot(path=str(artifacts_dir / "dashboard-review.png"))
            browser.close()
        assert not app.render_errors, app.render_errors
    finally:
        app.stop()
