"""Probe (F1): no file of a run can put script or an element on the dashboard's page.

Round 2 found script running from ``RUN/search.json`` (``fmt()`` returned non-numbers unescaped,
several fields went into Markdown raw) and a string ``success_rate`` in a truth file crashing the
panels. Escaping is now structural (``dashboard/text.py``): a panel's Markdown and HTML elements
take only ``Markdown`` / ``Html`` built from code's templates with every argument escaped. Here
every panel is walked with a hostile run (run.sqlite), search.json, truth files and the records a
snapshot seeds: rendered without a browser (every element checked, no plain string written, no
render error), then in Chromium, tab by tab, where no script may run and no element be injected.
"""
from __future__ import annotations

import json
import re
import time

import pytest

from sec_dash_fixtures import (CHROMIUM, INJECTED_JS, SNAPSHOT_NOTE, _free_port, _wait, hostile_search, js,
                               make_everything_hostile, open_dashboard)
from test_sec_dashboard_escape import _check, _handles, _markdown

TABS = ("Threshold", "Factors", "Queue", "Neighbours", "Map", "Policies", "Search")


@pytest.fixture
def everything_hostile(synthetic_run):
    make_everything_hostile(synthetic_run)
    return synthetic_run


def _app(store):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    model = DashboardModel(store, audit=False, message=SNAPSHOT_NOTE)
    it = model.review.current
    if it is not None:
        model.select(it.factor, it.obs_id, it.camera)  # the neighbours panel shows something
    return DashboardApp(model, host="127.0.0.1", port=_free_port())


def test_every_panel_renders_hostile_files_as_text(everything_hostile):
    from roboart.dashboard import text

    getattr(text, "RAW_WRITES", []).clear()
    app = _app(everything_hostile)
    seen: dict[str, str] = {}
    try:
        app.render(set(app.panels) | {"status"})
        _check(app, _markdown(), seen)  # the six search.json fields that ran script
        app.render_slow()
        _check(app, _markdown(), seen)
        assert not app.render_errors, app.render_errors  # a string success_rate crashed the panels
        (everything_hostile.root / "search.json").write_text(json.dumps(hostile_search()))  # every field
        app.render({"search"})
        _check(app, _markdown(), seen)
        search = app.panels["search"]
        summary = search.gui_summary.content + search.gui_tree.content
        assert "stopped" in summary and "onerror" in summary  # shown, as text
        for model_policy in app.model.policies:
            app.model.set_policy(model_policy)
            app.model.dirty.take()
            app.render(set(app.panels) | {"status"})
            app.render_slow()
            _check(app, _markdown(), seen)
        assert not app.render_errors, app.render_errors
        warned = " ".join(t.warning or "" for t in app.model.thresholds.values())
        assert "success_rate must be a number in [0, 1]" in warned, warned  # one clear line instead
        assert not text.RAW_WRITES, text.RAW_WRITES  # every element got escaped markup, none a plain str
    finally:
        app.server.stop()
    assert len(seen) >= 20, sorted(seen)


def test_panel_sources_build_markup_only_from_templates():
    """The panels may make Markdown / Html from a string literal only (the rest goes through md()/html())."""
    import ast
    from pathlib import Path

    import roboart.dashboard.panels as panels

    for path in [*Path(panels.__file__).parent.glob("*.py"), Path(panels.__file__).parents[1] / "app.py",
                 Path(panels.__file__).parents[1] / "workbench.py"]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) in ("Markdown", "Html"):
                args = node.args
                ok = len(args) == 1 and _literal(args[0])
                allowed = path.name == "app.py" and ast.unparse(node) == "Markdown(m.audit_status())"
                assert ok or allowed, f"{path.name}:{node.lineno}: {ast.unparse(node)}"


def _literal(node) -> bool:
    """A conditional / concatenation / f-string of literals and numbers formatted in code."""
    import ast

    if isinstance(node, ast.Constant):
        return isinstance(node.value, str)
    if isinstance(node, ast.Name):  # a module constant of code's own text (CSS, colours)
        return node.id.isupper()
    if isinstance(node, ast.IfExp):
        return _literal(node.body) and _literal(node.orelse)
    if isinstance(node, ast.BinOp):
        if isinstance(node.op, ast.Mult):  # "---|" * len(columns)
            return _literal(node.left)
        return _literal(node.left) and _literal(node.right)
    if isinstance(node, ast.JoinedStr):  # numbers formatted with a spec (f"{100 * v:.0f}%"), module CONSTANTS
        return all(isinstance(v, ast.Constant) or (isinstance(v, ast.FormattedValue) and (
            v.format_spec is not None or (isinstance(v.value, ast.Name) and v.value.id.isupper())))
            for v in node.values)
    return False


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium")
def test_chromium_walk_finds_no_script_and_no_injected_element(everything_hostile, artifacts_dir):
    from playwright.sync_api import sync_playwright

    app = _app(everything_hostile).start()
    try:
        with sync_playwright() as p:
            browser, page = open_dashboard(p, app.url)
            page.get_by_text("looks fine", exact=False).first.wait_for(timeout=20_000)  # the workbench
            for tab in TABS:
                page.get_by_role("tab", name=re.compile(tab)).first.click()
                time.sleep(1.0)  # an injected script would have run by now
                assert page.evaluate(INJECTED_JS) == [], tab
                assert page.evaluate("() => window.__pwned") is None, tab
                page.screenshot(path=str(artifacts_dir / f"dashboard-walk-{tab.lower()}.png"))
            # the Search tab is open: the six fields shown literally; then every field hostile, by Reload
            shown = page.get_by_text("after round 0", exact=False).first.inner_text().replace("\u2060", "")
            assert js(25) in shown and js(26) in shown, shown
            (everything_hostile.root / "search.json").write_text(json.dumps(hostile_search()))
            page.get_by_role("button", name="Reload search.json").click()
            page.get_by_text("stopped", exact=False).first.wait_for(timeout=15_000)
            _wait(lambda: js(24) in page.get_by_text("stopped", exact=False).first.inner_text().replace("\u2060", ""))
            time.sleep(1.0)
            assert page.evaluate(INJECTED_JS) == [] and page.evaluate("() => window.__pwned") is None
            assert js(24) in page.get_by_text("stopped", exact=False).first.inner_text().replace("\u2060", "")
            page.screenshot(path=str(artifacts_dir / "dashboard-walk-search-hostile.png"))
            time.sleep(2.0)  # the figures (mathtext names) and the neighbours arrive after the numbers
            assert page.evaluate(INJECTED_JS) == [] and page.evaluate("() => window.__pwned") is None
            browser.close()
        assert _wait(lambda: not app.render_errors, 1.0), app.render_errors
    finally:
        app.stop()
