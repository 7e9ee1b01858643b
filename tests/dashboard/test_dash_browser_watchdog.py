"""A browser test that hangs fails in minutes, not at CI's limit: the watchdog in tests/conftest.py
kills its Chromium and Playwright driver, and Playwright raises."""
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_dash_browser import CHROMIUM

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium")]

HANGING = '''
import pytest
from test_dash_browser import launch_chromium

pytestmark = pytest.mark.browser


def test_a_page_that_never_answers():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        page = launch_chromium(p).new_page()
        page.set_content("<p>busy</p>")
        page.evaluate("() => { while (true) {} }")  # the renderer never answers again
'''


def test_a_hung_browser_test_fails_within_the_watchdogs_limit(tmp_path):
    here = Path(__file__).resolve().parent
    (tmp_path / "test_hang.py").write_text(HANGING)
    (tmp_path / "conftest.py").write_text((here.parent / "conftest.py").read_text())
    env = {**os.environ, "ROBOART_BROWSER_LIMIT_S": "8", "PYTHONPATH": os.pathsep.join([str(here), str(here.parent), os.environ.get("PYTHONPATH", "")])}
    start = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-o", "timeout=0",
                          "-o", "addopts=", "--rootdir", str(tmp_path), str(tmp_path / "test_hang.py")],
                         capture_output=True, text=True, env=env, timeout=240)
    took = time.monotonic() - start
    assert out.returncode == 1, out.stdout[-2000:] + out.stderr[-2000:]
    assert "1 failed" in out.stdout and "browser watchdog: killed" in out.stdout + out.stderr
    assert took < 120, took


def test_a_stuck_reap_pauses_the_driver_for_a_second(monkeypatch):
    """The livelock's signature (a Chromium process in shrink_dcache_parent twice in a row) makes
    the watchdog stop and continue the driver, and nothing is killed."""
    import signal

    import browser_watchdog as bw

    sent = []
    monkeypatch.setattr(bw.os, "kill", lambda pid, sig: sent.append((pid, sig)))
    monkeypatch.setattr(bw.time, "sleep", lambda s: None)
    monkeypatch.setattr(bw, "_stuck_in_dcache", lambda pid: pid == 2)
    dog = bw.BrowserWatchdog(60)
    dog.seen = {1: (100, True), 2: (200, False), 3: (200, False)}
    strikes: dict = {}
    dog._unstick(strikes)
    assert sent == [] and strikes == {2: 1, 3: 0}  # once is not yet stuck
    dog._unstick(strikes)
    assert sent == [(1, signal.SIGSTOP), (1, signal.SIGCONT)] and dog.unstuck == 1
