"""The Search panel's texts follow RUN/search.json: the rounds, and the tree of factors parent ->
child with predicted success; no search, or an unreadable one, says so. Read on a real viser
server (no browser), and as the pure functions the panel shows."""
from __future__ import annotations

import json

import pytest

from roboart.dashboard.model import DashboardModel
from roboart.dashboard.panels.search import NO_SEARCH, rounds_text, summary_text, tree_text
from dash_app import app_factory, render

DOC = {
    "policy": "hybrid", "r_nom": 0.7, "budget": 1000, "edits_used": 800, "stopped": "budget",
    "settings": {"rounds": 3, "per_round": 2},
    "rounds": [{"round": 0, "factors": ["light_red", "mat_blue"], "edits": 400, "best": "light_red"},
               {"round": 1, "factors": ["r1_a", "r1_b"], "edits": 400, "best": "r1_b"}],
    "factors": [
        {"name": "r1_b", "round": 1, "kind": "combination", "parents": ["light_red", "mat_blue"],
         "predicted_success": 0.05, "ci_low": 0.01, "ci_high": 0.2, "n_kept": 40, "n_discarded": 0,
         "describe": "resurface(mat, blue) + relight(red)"},
        {"name": "light_red", "round": 0, "kind": "library", "parents": [], "predicted_success": 0.1,
         "ci_low": 0.04, "ci_high": 0.22, "n_kept": 50, "n_discarded": 0, "describe": "relight(red)"},
        {"name": "r1_a", "round": 1, "kind": "mutation", "parents": ["light_red"], "predicted_success": 0.5,
         "ci_low": 0.36, "ci_high": 0.64, "n_kept": 50, "n_discarded": 0, "describe": "relight(#dc1e7d)"},
        {"name": "mat_blue", "round": 0, "kind": "library", "parents": [], "predicted_success": None,
         "ci_low": None, "ci_high": None, "n_kept": 0, "n_discarded": 50, "describe": "resurface(mat, blue)"},
    ],
}


def test_the_texts_show_rounds_and_the_tree():
    s = summary_text(DOC)
    assert "**hybrid**" in s and "800 edits of a budget of 1000" in s and "stopped: **budget**" in s
    assert "1 proposal(s) predicted below R_nom / 2 = 0.350" in s
    rows = rounds_text(DOC).splitlines()
    assert rows[2] == "| 0 | 2 | 400 | light\\_red 0.10 |" and rows[3] == "| 1 | 2 | 400 | r1\\_b 0.05 |"
    tree = tree_text(DOC).splitlines()
    assert tree[0].startswith("- **light\\_red** · round 0 · 0.10 [0.04, 0.22], 50 kept")
    # children under their first parent, in rank order; a combination names its other parent
    assert tree[1].startswith("  - **r1\\_b** (+ mat\\_blue) · round 1 · 0.05 [0.01, 0.20], 40 kept")
    assert tree[2].startswith("  - **r1\\_a** · round 1 · 0.50")
    assert tree[3].startswith("- **mat\\_blue** · round 0 · no kept edit (50 discarded)")
    assert len(tree) == 4
    assert tree_text(DOC, limit=2).splitlines()[-1] == "_… 2 more in search.json_"


@pytest.fixture
def app_on():
    with app_factory() as make:
        yield make


def test_the_panel_reads_the_runs_search_json(synthetic_run, app_on):
    m = DashboardModel(synthetic_run, audit=False)
    app = app_on(m)
    panel = app.panels["search"]
    assert panel.gui_summary.content == NO_SEARCH and panel.gui_tree.content == ""
    (synthetic_run.root / "search.json").write_text(json.dumps(DOC))
    m.dirty.mark("search")  # what "Reload search.json" does
    render(app)
    assert panel.gui_summary.content == summary_text(DOC)
    assert panel.gui_rounds.content == rounds_text(DOC) and panel.gui_tree.content == tree_text(DOC)
    (synthetic_run.root / "search.json").write_text("{not json")
    render(app)
    assert "is not readable" in panel.gui_summary.content and panel.gui_tree.content == ""
