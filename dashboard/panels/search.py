"""Search panel: the rounds of a ``roboart search`` in this run (``RUN/search.json``) and its tree
of factors, parent -> child, each with its predicted success and Wilson interval.

The texts are pure functions of the search document (:func:`summary_text`, :func:`rounds_text`,
:func:`tree_text`), so that they can be checked without a browser; the panel shows them and
re-reads the file on "Reload" (a search still running rewrites it after every round).
"""
from __future__ import annotations

import json
from typing import Any

from ..text import plain
from .base import Panel, fmt

NO_SEARCH = "_No search in this run: `roboart search CONFIG --out RUN_DIR` writes search.json here._"
MAX_TREE_LINES = 200  # a long search shows its first lines, then a count


def read_doc(root: Any) -> tuple[dict[str, Any] | None, str | None]:
    """(the search document, None), (None, None) without one, or (None, why it is unreadable)."""
    path = root / "search.json"
    if not path.is_file():
        return None, None
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        return None, f"search.json is not readable ({exc})"
    if not isinstance(doc, dict) or not isinstance(doc.get("factors"), list):
        return None, "search.json holds no list of factors"
    return doc, None


def _pred(f: dict[str, Any]) -> str:
    if f.get("predicted_success") is None:
        return f"no kept edit ({int(f.get('n_discarded') or 0)} discarded)"
    return (f"{fmt(f['predicted_success'], 2)} [{fmt(f.get('ci_low'), 2)}, {fmt(f.get('ci_high'), 2)}], "
            f"{int(f.get('n_kept') or 0)} kept")


def summary_text(doc: dict[str, Any]) -> str:
    budget = doc.get("budget")
    used = f"{doc.get('edits_used', 0)} edits" + (f" of a budget of {budget}" if budget else "")
    s = doc.get("settings") or {}
    below = ""
    r_nom = doc.get("r_nom")
    if isinstance(r_nom, (int, float)):
        n = sum(1 for f in doc["factors"] if f.get("round", 0) >= 1 and f.get("predicted_success") is not None
                and f["predicted_success"] < r_nom / 2)
        below = f" · {n} proposal(s) predicted below R_nom / 2 = {r_nom / 2:.3f}"
    return (f"Policy **{plain(doc.get('policy', '–'))}** · R_nom {fmt(r_nom, 2)} · "
            f"{len(doc.get('rounds') or [])} round(s) (asked: {s.get('rounds', '–')} after round 0, "
            f"{s.get('per_round', '–')} per round) · {plain(used)} · stopped: **{plain(doc.get('stopped', '–'))}**{below}")


def rounds_text(doc: dict[str, Any]) -> str:
    by_name = {f["name"]: f for f in doc["factors"]}
    lines = ["| round | factors | edits | lowest predicted |", "|---|---|---|---|"]
    for r in doc.get("rounds") or []:
        best = by_name.get(r.get("best") or "")
        low = "–" if best is None or best.get("predicted_success") is None else (
            f"{plain(best['name'])} {fmt(best['predicted_success'], 2)}")
        lines.append(f"| {r.get('round')} | {len(r.get('factors') or [])} | {r.get('edits', '–')} | {low} |")
    return "\n".join(lines)


def tree_text(doc: dict[str, Any], limit: int = MAX_TREE_LINES) -> str:
    """Round-0 factors as roots, each proposal under its first parent (a combination names the
    other parent too), children in rank order; one line per factor."""
    factors = doc["factors"]
    names = {f["name"] for f in factors}
    children: dict[str, list[dict[str, Any]]] = {}
    roots = []
    for f in factors:  # factors are in rank order already
        parents = [p for p in f.get("parents") or [] if p in names]
        if parents:
            children.setdefault(parents[0], []).append(f)
        else:
            roots.append(f)
    lines: list[str] = []

    def walk(f: dict[str, Any], depth: int) -> None:
        if len(lines) >= limit:
            return
        other = [p for p in (f.get("parents") or [])[1:]]
        extra = f" (+ {', '.join(plain(p) for p in other)})" if other else ""
        lines.append(f"{'  ' * depth}- **{plain(f['name'])}**{extra} · round {f.get('round', 0)} · {_pred(f)} · "
                     f"{plain(f.get('describe', ''))}")
        for c in children.get(f["name"], []):
            walk(c, depth + 1)

    for f in roots:
        walk(f, 0)
    if len(lines) >= limit and len(factors) > limit:
        lines.append(f"_… {len(factors) - limit} more in search.json_")
    return "\n".join(lines)


class SearchPanel(Panel):
    key = "search"
    title = "Search"

    def build(self) -> None:
        g = self.gui
        self.gui_reload = g.add_button("Reload search.json", hint="a running search rewrites it after each round")
        self.gui_summary = g.add_markdown(NO_SEARCH)
        self.gui_rounds = g.add_markdown("")
        self.gui_tree = g.add_markdown("")

        @self.gui_reload.on_click
        def _(_event) -> None:
            self.model.dirty.mark(self.key)

    def render(self) -> None:
        doc, error = read_doc(self.model.store.root)
        if doc is None:
            self.gui_summary.content = NO_SEARCH if error is None else f"**{plain(error)}**"
            self.gui_rounds.content = self.gui_tree.content = ""
            return
        self.gui_summary.content = summary_text(doc)
        self.gui_rounds.content = rounds_text(doc)
        self.gui_tree.content = tree_text(doc)
