"""Probe: text from outside the project's code cannot inject HTML or script into the dashboard.

viser renders Markdown with raw HTML, so a critic's reply stored in ``decisions.reasoning`` (a
shared run.sqlite carries it to whoever opens it), a typed prompt, a factor's name or description,
a policy, observation or camera name, a job's error or the header message could run script in every
connected tab. Everything outside goes through ``roboart.dashboard.text`` (``plain`` for Markdown,
``html_text`` for HTML). Checked three ways: ``plain`` itself through a CommonMark renderer; every
Markdown / HTML element of every panel rendered from a hostile run; and the page in Chromium.
"""
from __future__ import annotations

import html
import re
import time

import pytest

from sec_dash_fixtures import (CATEGORY, CHROMIUM, INSTRUCTION, MESSAGE, NAMES, PROMPT, REASONING,  # noqa: F401
                               _free_port, _wait, hostile_run, open_dashboard)

from roboart.dashboard.text import plain

WORD_JOINER = "\u2060"  # invisible; plain() puts it into URLs so that GFM does not make them links

TAGS = re.compile(r"<(iframe|img|script|i|u|s|b|a|h\d|ul|ol|li|blockquote|del|code|pre|table)\b", re.I)
HOSTILE_TEXTS = [REASONING, PROMPT, INSTRUCTION, MESSAGE, CATEGORY, *NAMES.values(),
                 "it's \"quoted\" & <b>bold</b> &amp; \\back\\slash\\ `code` ~~del~~ www.example.com",
                 "# heading\n- item\n1. one\n> quote\n===\n    indented\n| a | b |\n|---|---|", "a_b_c *x* __y__ !"]


def _markdown():
    mdit = pytest.importorskip("markdown_it")  # CommonMark (viser's own dependency rich brings it)
    return mdit.MarkdownIt("commonmark", {"html": True}).enable(["table", "strikethrough", "linkify"]) \
        if _has_linkify() else mdit.MarkdownIt("commonmark", {"html": True}).enable(["table", "strikethrough"])


def _has_linkify() -> bool:
    try:
        import linkify_it  # noqa: F401
        return True
    except ImportError:
        return False


def _shown(rendered: str) -> str:
    """The text a reader sees in rendered Markdown of one paragraph."""
    s = re.sub(r"<br\s*/?>\n?", "\n", rendered.strip())
    s = re.sub(r"^<p>|</p>$", "", s)
    return html.unescape(s).replace(WORD_JOINER, "")


@pytest.mark.parametrize("text", HOSTILE_TEXTS)
def test_plain_renders_exactly_the_text(text):
    md = _markdown()
    out = md.render(plain(text))
    assert not TAGS.search(out), out
    assert out.count("<p>") == 1, out  # one paragraph: no headings, lists, quotes, tables, code blocks
    assert _shown(out) == "\n".join(line.strip() for line in text.splitlines())  # lines keep no indent
    # inside emphasis and in a table cell (one line) it stays literal too
    assert not TAGS.search(md.render(f"_{plain(text)}_").replace("<em>", ""))
    cell = md.render(f"| h |\n|---|\n| {plain(text, one_line=True)} |")
    assert cell.count("<tr>") == 2 and not TAGS.search(cell.replace("<table>", "")), cell


def test_html_text_escapes_for_html():
    from roboart.dashboard.text import html_text

    assert html_text('<img src=x onerror="a">') == "&lt;img src=x onerror=&quot;a&quot;&gt;"


def _handles(app):
    """Every Markdown and HTML element of the app and its panels, as (where, viser handle, made
    through SafeGui: text.py's SafeElement)."""
    import viser

    try:
        from roboart.dashboard.text import SafeElement
    except ImportError:  # before escaping by type: every element is a bare viser handle
        SafeElement = ()

    owners = [app, *app.panels.values()]
    for owner in owners:
        for name, h in vars(owner).items():
            where = f"{type(owner).__name__}.{name}"
            if SafeElement and isinstance(h, SafeElement):
                yield where, h.handle, True
            elif isinstance(h, (viser.GuiMarkdownHandle, viser.GuiHtmlHandle)):
                yield where, h, False


# the only images the page's HTML may hold: a class named in code and a data URI of this process's PNG
OWN_IMAGE = re.compile(r'<img class="rbw-img" src="data:image/png;base64,[A-Za-z0-9+/=]+">')


def _check(app, md, seen):
    import viser

    bare = []
    for where, h, safe in _handles(app):
        if not safe:
            bare.append(where)
        content = h.content
        if isinstance(h, viser.GuiMarkdownHandle):
            assert "<" not in content, f"{where}: {content!r}"
            rendered = md.render(content)
        else:
            rendered = OWN_IMAGE.sub("", content)
        assert not re.search(r"<(iframe|img|script|i|u|s|b|a)\b", rendered), f"{where}: {rendered!r}"
        seen[where] = content
    assert not bare, f"Markdown / HTML elements not made through SafeGui: {bare}"


def test_every_panel_escapes_outside_text(hostile_run):
    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    md = _markdown()
    store = hostile_run

    def failing_job(model, factor, on_progress):
        on_progress(MESSAGE, 1, 2)
        raise RuntimeError(MESSAGE)

    model = DashboardModel(store, audit=False, message=MESSAGE, job_fn=failing_job)
    model.audit_enabled, model.audit_error = True, MESSAGE
    app = DashboardApp(model, host="127.0.0.1", port=_free_port())
    seen: dict[str, str] = {}
    try:
        everything = set(app.panels) | {"status"}
        app.render(everything)
        app.render_slow()
        _check(app, md, seen)
        assert html.escape(REASONING) in app.panels["workbench"].gui_view.content  # shown, as text

        evil = NAMES["laptop"]
        factors = app.panels["factors"]
        factors.gui_factor.value = evil  # its name, category, params, instruction, prompts
        factors.gui_new_text.value = PROMPT
        factors._interpret()
        _check(app, md, seen)
        model.run_factor(store.factor(evil))  # fails with the hostile message
        assert model.jobs.wait(30)
        factors._launched = evil
        model.reviewer = MESSAGE  # whoever the reviewer says they are
        model.override("reject")  # a human override: the critic's reasoning is quoted as well
        app.panels["workbench"]._act("choose", 99)
        model.dirty.take()
        app.render(everything)
        app.render_slow()
        _check(app, md, seen)
        view = app.panels["workbench"].gui_view.content
        assert "Human: rejected every candidate" in view and html.escape(MESSAGE) in view
        assert html.escape(REASONING) in view
        model.set_compare(True)
        model.set_policy(NAMES["diffusion"])
        model.select(evil, store.scores(NAMES["diffusion"], evil)[0][0], NAMES["wrist"])
        model.dirty.take()
        app.render(everything)
        app.render_slow()
        _check(app, md, seen)
        assert "RuntimeError" in factors.gui_job.content
        assert not app.render_errors, app.render_errors
    finally:
        app.server.stop()
    assert len(seen) >= 15, sorted(seen)


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's Chromium at /usr/bin/chromium")
def test_review_tab_runs_no_injected_script(hostile_run, artifacts_dir):
    from playwright.sync_api import sync_playwright

    from roboart.dashboard.app import DashboardApp
    from roboart.dashboard.model import DashboardModel

    model = DashboardModel(hostile_run, audit=False, message=MESSAGE)
    app = DashboardApp(model, host="127.0.0.1", port=_free_port()).start()
    injected = """() => [...document.querySelectorAll("iframe, img, script, a, i, u, s, b")]
        .filter(e => !(e.className === "rbw-img" && e.getAttribute("src").startsWith("data:image/png;base64,")))
        .filter(e => e.tagName === "IFRAME" || e.getAttribute("src") === "x"
                     || /pwned|evil|diffusion|edit_000|wrist|distractor/.test(e.outerHTML))
        .map(e => e.outerHTML.slice(0, 160))"""
    try:
        with sync_playwright() as p:
            browser, page = open_dashboard(p, app.url)
            page.get_by_role("tab", name=re.compile("Review")).click()
            page.get_by_text("looks fine", exact=False).first.wait_for(timeout=15_000)
            time.sleep(1.0)  # an injected script would have run by now
            assert page.evaluate(injected) == []
            assert page.evaluate("() => window.__pwned") is None
            # the reasoning reads literally, as the critic wrote it
            shown = page.get_by_text("looks fine", exact=False).first.inner_text().replace(WORD_JOINER, "")
            assert REASONING in shown, shown
            assert MESSAGE in page.get_by_text("file_name_", exact=False).first.inner_text()
            page.screenshot(path=str(artifacts_dir / "dashboard-hostile-review.png"))
            page.get_by_role("tab", name=re.compile("Factors")).click()
            page.get_by_text("bold = scored", exact=False).first.wait_for(timeout=15_000)
            time.sleep(0.5)
            assert page.evaluate(injected) == []
            assert NAMES["laptop"] in page.get_by_text("Factors: ", exact=False).first.inner_text()
            page.screenshot(path=str(artifacts_dir / "dashboard-hostile-factors.png"))
            page.get_by_role("tab", name=re.compile("Threshold")).click()
            time.sleep(0.5)
            assert page.evaluate(injected) == [] and page.evaluate("() => window.__pwned") is None
            page.screenshot(path=str(artifacts_dir / "dashboard-hostile-threshold.png"))
            browser.close()
        assert _wait(lambda: not app.render_errors, 1.0), app.render_errors
    finally:
        app.stop()
