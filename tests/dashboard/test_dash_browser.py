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


# headless, no network chatter, and shared memory in /tmp: a container's /dev/shm is often 64 MB,
# which a page of images outgrows (its renderer then stalls or dies)
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-dev-shm-usage"]


def launch_chromium(p):
    """Debian's Chromium through Playwright ``p`` (one browser a test: more pages or contexts in it)."""
    return p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)


def open_dashboard(p, url: str, width: int = 1400, height: int = 1000):
    """Debian's Chromium on the dashboard, once its numbers are drawn."""
    browser = launch_chromium(p)
    page = browser.new_page(viewport={"width": width, "height": height})
    page.goto(url)
    page.get_by_text("quantile level").first.wait_for(timeout=120_000)  # a loaded 2-core machine is slow
    return browser, page


def scroll_to(locator, block: str = "center", timeout: float = 15_000) -> None:
    """Scroll the element ``locator`` finds into view (``block``: start | center), for a screenshot.
    Through an element handle: ``locator.evaluate`` has no time limit once the element is found."""
    handle = locator.element_handle(timeout=timeout)
    try:
        handle.evaluate("(e, block) => e.scrollIntoView({block})", block)
    except Exception:  # re-rendered meanwhile (detached): any view of it will do
        locator.scroll_into_view_if_needed(timeout=timeout)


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


def _screen_points(app, points):
    """Project world points to the (only) client's canvas pixels with its reported camera."""
    import numpy as np
    import viser.transforms as tf

    [client] = app.server.get_clients().values()
    cam = client.camera
    R = tf.SO3(np.asarray(cam.wxyz)).as_matrix()  # world <- camera (OpenCV: +z forward, +y down)
    pc = (np.asarray(points, float) - np.asarray(cam.position)) @ R  # (M, 3) in camera frame
    f = (cam.image_height / 2) / np.tan(cam.fov / 2)
    uv = f * pc[:, :2] / pc[:, 2:3] + [cam.image_width / 2, cam.image_height / 2]
    return uv, (cam.image_width, cam.image_height), pc[:, 2]


def _click_a_point(app, model, page):
    """Click the map point that stands furthest from the others on screen; return its label."""
    import numpy as np

    emap = model.embedding_map()
    uv, (w, h), depth = _screen_points(app, emap.points)
    inside = (depth > 0) & (uv[:, 0] > 20) & (uv[:, 0] < w - 20) & (uv[:, 1] > 20) & (uv[:, 1] < h - 20)
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2) + np.eye(len(uv)) * 1e9
    score = np.where(inside & np.array([f != "nominal" for f, _ in emap.labels]), d.min(1), -1)
    i = int(np.argmax(score))
    box = page.locator("canvas").first.bounding_box()
    page.mouse.click(box["x"] + uv[i, 0] * box["width"] / w, box["y"] + uv[i, 1] * box["height"] / h)
    return emap.labels[i]


def test_dashboard_in_chromium(synthetic_run, artifacts_dir):
    from playwright.sync_api import sync_playwright

    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    import numpy as np

    from dash_synthetic import add_factor_edits, add_policy_factor

    store = synthetic_run
    rng = np.random.default_rng(3)

    def fake_pipeline(model, factor, on_progress):  # a test double for the core pipeline
        _f, kept = add_factor_edits(store, rng, factor.name, factor.identity["category"], store.observation_ids("edit"),
                                    factor=factor)
        on_progress("edit", 1, 2)
        time.sleep(0.5)
        for pol in ("hybrid", "diffusion"):
            add_policy_factor(store, pol, factor.name, kept, 1.0, np.asarray(store.embeddings(pol, "nominal")[1]),
                              3, rng)
        on_progress("score", 2, 2)

    model = DashboardModel(store, audit=False, job_fn=fake_pipeline)
    app = DashboardApp(model, host="127.0.0.1", port=_free_port()).start()
    try:
        assert app.server.get_host() == "127.0.0.1"
        with sync_playwright() as p:
            browser, page = open_dashboard(p, app.url)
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

            # click a point of the 3-D embedding map: its observation becomes the selection
            page.get_by_role("button", name="Map", exact=True).click()  # the map fills the page
            page.get_by_role("tab", name=re.compile("Map")).click()
            time.sleep(2.0)  # the map (a slow render) and the client's camera report
            assert _wait(lambda: len(app.server.get_clients()) == 1 and all(
                c.camera.update_timestamp > 0 for c in app.server.get_clients().values()))
            label = _click_a_point(app, model, page)
            assert _wait(lambda: (model.selection.factor, model.selection.obs_id) == label), \
                (label, model.selection)
            page.get_by_text(f"Selected {label[1]}").first.wait_for(timeout=10_000)

            # review: the clicked observation is under review; accept its candidate -> a human override
            page.get_by_role("button", name="Review", exact=True).click()
            page.get_by_role("tab", name="Queue").click()
            page.get_by_text(f"observation {label[1]}", exact=False).first.wait_for(timeout=10_000)
            item = model.review.current
            assert (item.factor, item.obs_id) == label
            assert not store.overrides()
            page.get_by_role("button", name="Accept", exact=True).click()
            assert _wait(lambda: len(store.overrides()) == 1)
            row = store.overrides()[0]
            assert (row["obs_id"], row["factor"], row["camera"]) == (item.obs_id, item.factor, item.camera)
            assert row["accepted"]
            assert store.effective_decision(item.obs_id, item.factor, item.camera).source == "human"
            page.get_by_text("Reviewed 1 of", exact=False).first.wait_for(timeout=10_000)  # and on to the next
            time.sleep(0.5)
            page.screenshot(path=str(artifacts_dir / "dashboard-review.png"))

            # factors: type a prompt, see what it was understood as, run it in the background
            page.get_by_role("tab", name=re.compile("Factors")).click()
            box = page.locator("xpath=//*[normalize-space(text())='Prompt']/following::input[1]").first
            box.fill("purple mat")
            box.press("Enter")
            page.get_by_role("button", name="Interpret").click()
            page.get_by_text("understood").first.wait_for(timeout=10_000)
            page.get_by_role("button", name="Add and run").click()
            assert _wait(lambda: store.factor("mat_purple") is not None and "mat_purple" in model.threshold.data.factors,
                         timeout=30)
            page.get_by_text("mat_purple done").first.wait_for(timeout=10_000)
            page.screenshot(path=str(artifacts_dir / "dashboard-factors.png"))
            browser.close()
        assert not app.render_errors, app.render_errors
    finally:
        app.stop()
