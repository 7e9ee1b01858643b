"""Search panel: the rounds of a ``roboart search`` in this run (``RUN/search.json``) and its tree
of factors, parent -> child, each with its predicted success and Wilson interval.

The texts are pure functions of the search document (:func:`summary_text`, :func:`rounds_text`,
:func:`tree_text`), so that they can be checked without a browser; the panel shows them and
re-reads the file on "Reload" (a search still running rewrites it after every round).
"""
from __future__ import annotations

import json
from typing import Any

from ..text import Markdown, cell, md, plain
from .base import Panel, fmt

NO_SEARCH = Markdown("_No search in this run: `roboart search CONFIG --out RUN_DIR` writes search.json here._")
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
    # a factor is an object with a name (the texts below escape every value, whatever its type)
    doc["factors"] = [f for f in doc["factors"] if isinstance(f, dict) and isinstance(f.get("name"), str)]
    if not isinstance(doc.get("rounds"), list):
        doc["rounds"] = []
    doc["rounds"] = [r for r in doc["rounds"] if isinstance(r, dict)]
    if not isinstance(doc.get("settings"), dict):
        doc["settings"] = {}
    return doc, None


def _count(v: Any) -> int:
    """A count from the file (n_kept, n_discarded): a non-negative int, else 0."""
    return v if isinstance(v, int) and not isinstance(v, bool) and v >= 0 else 0


def _number(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def _pred(f: dict[str, Any]) -> Markdown:
    if f.get("predicted_success") is None:
        return md("no kept edit ({} discarded)", _count(f.get("n_discarded")))
    return md("{} [{}, {}], {} kept", fmt(f["predicted_success"], 2), fmt(f.get("ci_low"), 2),
              fmt(f.get("ci_high"), 2), _count(f.get("n_kept")))


def _round(f: dict[str, Any]) -> float:
    r = _number(f.get("round"))
    return 0.0 if r is None else r


def summary_text(doc: dict[str, Any]) -> Markdown:
    budget = doc.get("budget")
    used = md("{} edits", fmt(doc.get("edits_used", 0))) + (md(" of a budget of {}", fmt(budget)) if budget else "")
    s = doc.get("settings") or {}
    below = Markdown("")
    r_nom = _number(doc.get("r_nom"))
    if r_nom is not None:
        n = sum(1 for f in doc["factors"] if _round(f) >= 1 and _number(f.get("predicted_success")) is not None
                and _number(f["predicted_success"]) < r_nom / 2)
        below = md(" · {} proposal(s) predicted below R_nom / 2 = {:.3f}", n, r_nom / 2)
    return md("Policy **{}** · R_nom {} · {} round(s) (asked: {} after round 0, {} per round) · {} · "
              "stopped: **{}**{}", doc.get("policy", "–"), fmt(doc.get("r_nom"), 2), len(doc.get("rounds") or []),
              fmt(s.get("rounds", "–")), fmt(s.get("per_round", "–")), used, doc.get("stopped", "–"), below)


def rounds_text(doc: dict[str, Any]) -> Markdown:
    by_name = {f["name"]: f for f in doc["factors"]}
    lines = [Markdown("| round | factors | edits | lowest predicted |"), Markdown("|---|---|---|---|")]
    for r in doc.get("rounds") or []:
        best = r.get("best")
        best = by_name.get(best) if isinstance(best, str) else None
        low = Markdown("–") if best is None or best.get("predicted_success") is None else (
            md("{} {}", best["name"], fmt(best["predicted_success"], 2)))
        factors = r.get("factors")
        lines.append(md("| {} | {} | {} | {} |", cell(fmt(r.get("round"))),
                        len(factors) if isinstance(factors, list) else 0, cell(fmt(r.get("edits", "–"))), cell(low)))
    return Markdown("\n").join(lines)


def tree_text(doc: dict[str, Any], limit: int = MAX_TREE_LINES) -> Markdown:
    """Round-0 factors as roots, each proposal under its first parent (a combination names the
    other parent too), children in rank order; one line per factor."""
    factors = doc["factors"]
    names = {f["name"] for f in factors}
    children: dict[str, list[dict[str, Any]]] = {}
    roots = []
    for f in factors:  # factors are in rank order already
        if not isinstance(f.get("parents"), list):
            f["parents"] = []
        parents = [p for p in f["parents"] if isinstance(p, str) and p in names]
        if parents:
            children.setdefault(parents[0], []).append(f)
        else:
            roots.append(f)
    lines: list[Markdown] = []
    seen: set[int] = set()

    def walk(f: dict[str, Any], depth: int) -> None:
        if len(lines) >= limit or id(f) in seen:  # a cycle of parents is drawn once
            return
        seen.add(id(f))
        other = f["parents"][1:]
        extra = md(" (+ {})", Markdown(", ").join(plain(p, one_line=True) for p in other)) if other else ""
        lines.append(md("{}- **{}**{} · round {} · {} · {}", Markdown("  " * depth), plain(f["name"], one_line=True),
                        extra, fmt(f.get("round", 0)), _pred(f), plain(f.get("describe", ""), one_line=True)))
        for c in children.get(f["name"], []):
            walk(c, depth + 1)

    for f in roots:
        walk(f, 0)
    if len(lines) >= limit and len(factors) > limit:
        lines.append(md("_… {} more in search.json_", len(factors) - limit))
    return Markdown("\n").join(lines)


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
            self.gui_summary.content = NO_SEARCH if error is None else md("**{}**", error)
            self.gui_rounds.content = self.gui_tree.content = Markdown("")
            return
        self.gui_summary.content = summary_text(doc)
        self.gui_rounds.content = rounds_text(doc)
        self.gui_tree.content = tree_text(doc)
