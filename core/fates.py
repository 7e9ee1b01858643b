"""Every edit's fate, counted per factor and camera: kept, rejected by the critic, rejected by a
human, critic failed, edit failed (with the failures' reasons grouped), not decided yet.

A cell is one (observation, factor, camera) the run asked to edit. Its fate, from the run store:

- ``edit_failed`` — the editor failed on it (``edit_failures``; the cell has no edit, it is retried
  next run), its reason recorded;
- ``kept`` — its effective decision (a human override, else the critic's) keeps a candidate;
- ``rejected_human`` — a human override rejects every candidate;
- ``critic_failed`` — the critic could not judge it (``critic-failure``: retried next run);
- ``rejected_critic`` — the critic rejected every candidate;
- ``undecided`` — edited, no decision yet.

Reasons are grouped by their text with the numbers taken out ("no place for a 35x54 sprite…" and
"…a 30x51 sprite…" are one group), so that a page or a report can say "no place for a #x# sprite ×36".
Plain functions on a run store; the dashboard, ``report.md`` and the CLI summary all call them.
"""
from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

FATES = ("kept", "rejected_critic", "rejected_human", "critic_failed", "edit_failed", "undecided")
LABELS = {"kept": "kept", "rejected_critic": "rejected by the critic", "rejected_human": "rejected by a human",
          "critic_failed": "critic failed", "edit_failed": "edit failed", "undecided": "not decided yet"}
REASON_CHARS = 70  # a grouped reason is cut here ("…"): one line in a table cell


def reason_group(reason: str) -> str:
    """The group a failure reason belongs to: its first line, numbers as '#', at most REASON_CHARS."""
    text = (str(reason).strip().splitlines() or [""])[0]
    text = re.sub(r"\d+(?:\.\d+)?", "#", text)
    return text if len(text) <= REASON_CHARS else text[: REASON_CHARS - 1].rstrip() + "…"


@dataclass
class Fates:
    """The counts of one factor x camera (or a sum of them), with the edit failures' reasons grouped."""

    counts: Counter = field(default_factory=Counter)
    reasons: Counter = field(default_factory=Counter)  # reason_group -> number of failed edits

    def add(self, other: "Fates") -> "Fates":
        self.counts.update(other.counts)
        self.reasons.update(other.reasons)
        return self

    def __getitem__(self, fate: str) -> int:
        return int(self.counts.get(fate, 0))

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))

    def reason_text(self, most: int = 3) -> str:
        """'no place for a #x# sprite ×36; timeout ×2' (the most frequent first)."""
        return "; ".join(f"{r} ×{n}" for r, n in self.reasons.most_common(most))

    def line(self) -> str:
        """'96 kept, 3 rejected by the critic, 36 edit failed (no place for a #x# sprite ×36)'."""
        parts = [f"{self[f]} {LABELS[f]}" for f in FATES if self[f] or f in ("kept", "rejected_critic", "edit_failed")]
        text = ", ".join(parts)
        return text + (f" ({self.reason_text()})" if self.reasons else "")

    def as_dict(self) -> dict[str, Any]:
        return {**{f: self[f] for f in FATES}, "edit_failure_reasons": dict(self.reasons.most_common())}


def cell_fate(cell: dict[str, Any] | None, failure: str | None) -> str:
    """The fate of one cell from its ``review_cells()`` entry (None: not edited) and its failure reason."""
    if cell is None:
        return "edit_failed" if failure is not None else "undecided"
    ov, crit = cell.get("override"), cell.get("critic")
    if ov is not None:
        return "kept" if ov["accepted"] else "rejected_human"
    if crit is None:
        return "undecided"
    if crit.accepted:
        return "kept"
    return "critic_failed" if crit.source == "critic-failure" else "rejected_critic"


def edit_fates(store: Any, cells: dict | None = None) -> dict[str, dict[str, Fates]]:
    """factor -> camera -> :class:`Fates`, over every edited or failed cell of the run store."""
    cells = store.review_cells() if cells is None else cells
    failures = store.edit_failures()
    out: dict[str, dict[str, Fates]] = {}
    for key in set(cells) | set(failures):
        obs_id, factor, camera = key
        fate = cell_fate(cells.get(key), failures.get(key))
        fates = out.setdefault(factor, {}).setdefault(camera, Fates())
        fates.counts[fate] += 1
        if fate == "edit_failed":
            fates.reasons[reason_group(failures[key])] += 1
    return out


def factor_fates(per_camera: dict[str, Fates] | None) -> Fates:
    """One factor's counts over its cameras."""
    total = Fates()
    for f in (per_camera or {}).values():
        total.add(f)
    return total


def fates_markdown(fates: dict[str, dict[str, Fates]]) -> list[str]:
    """The fates as a Markdown table, one row per factor x camera (report.md)."""
    if not fates:
        return []
    lines = ["### Every edit's fate", "",
             "| factor | camera | kept | rejected by the critic | rejected by a human | critic failed | "
             "edit failed | not decided | why edits failed |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for factor in sorted(fates):
        for cam in sorted(fates[factor]):
            f = fates[factor][cam]
            why = f.reason_text().replace("|", "\\|")
            lines.append(f"| {factor} | {cam} | {f['kept']} | {f['rejected_critic']} | {f['rejected_human']} | "
                         f"{f['critic_failed']} | {f['edit_failed']} | {f['undecided']} | {why or '–'} |")
    return lines + [""]
