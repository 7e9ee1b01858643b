"""Probe (F9, the dashboard's part): text from outside has a size on the page and in the figures.

A 10 MB critic reasoning became 21 MB of workbench HTML on every render; a 1 MB factor name took
197 s in the figures and a nested ``$…$`` name raised RecursionError in matplotlib's mathtext.
Now every outside text on a page is cut with a visible "…(truncated, N chars)" and figures draw
names as plain text (``$`` escaped), cut to a label's length.
"""
from __future__ import annotations

import time

import pytest

from sec_dash_fixtures import MATH_NAME, replace_text


def _rename_factor(store, old: str, new: str) -> None:
    with store.transaction() as con:
        replace_text(con, {old: new})
    cfg = store.config
    for rel in cfg.get("truth", {}).values():  # the truth files name the factor too
        p = store.root / rel
        p.write_text(p.read_text().replace(old, new))


def test_a_10_mb_reasoning_is_cut_on_the_page(synthetic_run):
    from roboart.dashboard.model import DashboardModel
    from roboart.dashboard.workbench import PngCache, render_html, review_view

    n = 10_000_000
    with synthetic_run.transaction() as con:
        con.execute("UPDATE decisions SET reasoning = ?", ("why " * (n // 4),))
    model = DashboardModel(synthetic_run, audit=False)
    page = render_html(review_view(model, PngCache()))
    assert f"…(truncated, {n} chars)" in page
    assert len(page) < 500_000, len(page)


def test_outside_text_is_cut_in_markdown_too():
    from roboart.dashboard.text import MAX_TEXT, md, plain

    s = plain("a" * 3_000_000)
    assert len(s) < MAX_TEXT + 100 and s.endswith(r"…\(truncated, 3000000 chars\)")  # Markdown-escaped parentheses
    assert len(md("**{}**", "b" * 1_000_000)) < MAX_TEXT + 100


@pytest.mark.parametrize("name", [MATH_NAME, "$" + "^{x" * 300 + "}" * 300 + "$", "$a$ and $$ and $"],
                         ids=["nested-groups", "nested-superscripts", "dollars"])
def test_mathtext_names_are_drawn_as_text(synthetic_run, name):
    from roboart.dashboard import plots
    from roboart.dashboard.model import DashboardModel

    _rename_factor(synthetic_run, "light_red", name)
    model = DashboardModel(synthetic_run, audit=False)
    th = model.threshold
    assert name in th.data.factors
    t = time.perf_counter()
    assert plots.histograms(th).ndim == 3
    assert plots.figure6(th) is not None
    assert plots.compare(list(model.thresholds.values())).ndim == 3
    assert time.perf_counter() - t < 30


def test_a_200_kb_factor_name_is_cut_in_the_figures(synthetic_run):
    from roboart.dashboard import plots
    from roboart.dashboard.model import DashboardModel

    name = "long" * 50_000
    _rename_factor(synthetic_run, "light_red", name)
    model = DashboardModel(synthetic_run, audit=False)
    th = model.threshold
    t = time.perf_counter()
    plots.histograms(th)
    plots.figure6(th)
    plots.compare([th])
    assert time.perf_counter() - t < 15  # was ~200 s for 1 MB (cut to plots.MAX_LABEL characters now)
    assert len(plots.label(name)) <= plots.MAX_LABEL


def test_label_keeps_the_text():
    from roboart.dashboard.plots import label

    assert label("$x$ costs $5") == r"\$x\$ costs \$5"  # matplotlib shows each \$ as $
    assert label("plain") == "plain"
