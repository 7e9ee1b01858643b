"""Queue panel: the review queue, ordered by impact (``dashboard/queue.py``) or as the run made it,
filtered by factor, camera and status; progress ("reviewed 37 of 120 in this queue"); previous /
next; the next items and why they come first; the reviewer's name the decisions are recorded
under; and the export of every human decision (JSON and CSV, for ``roboart run --import-decisions``).
The item itself, its images and verdicts, fill the page (the workbench panel)."""
from __future__ import annotations

from ..review import ORDERS, STATUSES
from ..text import Markdown, cell, md
from .base import Panel

UPCOMING = 8
ORDER_LABELS = {"impact": "by impact (can change a prediction most)", "run": "as the run made them"}


class ReviewPanel(Panel):
    key = "review"
    session = None  # the browser tab's ReviewSession (the app sets it); None: the model's default one

    @property
    def s(self):
        return self.session if self.session is not None else self.model.session

    def build(self) -> None:
        g = self.gui
        self.gui_order = g.add_dropdown("Order", tuple(ORDER_LABELS[o] for o in ORDERS),
                                        initial_value=ORDER_LABELS[self.s.review.order])
        with g.add_folder("Filters"):
            self.gui_factor = g.add_dropdown("Factor", ("all",), initial_value="all")
            self.gui_camera = g.add_dropdown("Camera", ("all",) + tuple(self.model.cameras), initial_value="all")
            self.gui_status = g.add_dropdown("Status", STATUSES, initial_value="all",
                                             hint="to review: no human decision yet; kept / discarded: what the "
                                                  "decision (human, else critic) does; flagged: score above tau")
        self.gui_progress_bar = g.add_progress_bar(0.0, animated=False)
        self.gui_progress = g.add_markdown("")
        self.gui_nav = g.add_button_group("Navigate", ("◀ Previous", "Next ▶", "Re-rank"))
        self.gui_decision = g.add_markdown("")
        self.gui_upcoming = g.add_markdown("")
        self.gui_reviewer = g.add_text("Reviewer", self.s.reviewer, hint="recorded with every decision you make "
                                                                           "(each browser tab has its own)")
        self.gui_export = g.add_button("Export decisions (JSON + CSV)",
                                       hint="every human decision of this run, into the run directory")
        self.gui_export_info = g.add_markdown("")

        def filt(event) -> None:
            if event.client is None:
                return
            factor, camera = self.gui_factor.value, self.gui_camera.value
            order = next(o for o, label in ORDER_LABELS.items() if label == self.gui_order.value)
            rv = self.s.review
            if (order, factor, camera, self.gui_status.value) == (rv.order, rv.factor or "all", rv.filters.camera or "all",
                                                                  rv.filters.status):
                return  # the page echoing what render() set: the queue stays where it is
            self.model.set_queue(self.s, order=order, factor=None if factor == "all" else factor,
                                 camera=None if camera == "all" else camera, status=self.gui_status.value)

        for h in (self.gui_order, self.gui_factor, self.gui_camera, self.gui_status):
            h.on_update(filt)

        @self.gui_nav.on_click
        def _(event) -> None:
            v = event.target.value  # Re-rank: order by impact anew (the queue keeps its order while worked on)
            self.model.move("prev" if v.startswith("◀") else "rerank" if v == "Re-rank" else "next", self.s)

        @self.gui_reviewer.on_update
        def _(event) -> None:
            if event.client is not None:
                self.model.set_reviewer(self.gui_reviewer.value, self.s)

        @self.gui_export.on_click
        def _(_event) -> None:
            try:
                self.model.export_decisions()
            except Exception:  # the model keeps the reason in export_message
                pass

    def render(self) -> None:
        m = self.model
        rv = self.s.review
        options = ("all",) + tuple(m.factor_names())
        if tuple(self.gui_factor.options) != options:
            self.gui_factor.options = options
        f = rv.filters
        for h, v in ((self.gui_factor, rv.factor or "all"), (self.gui_camera, f.camera or "all"),
                     (self.gui_status, f.status), (self.gui_order, ORDER_LABELS[rv.order])):
            if h.value != v and v in h.options:
                h.value = v
        if self.gui_reviewer.value != self.s.reviewer:
            self.gui_reviewer.value = self.s.reviewer
        self.gui_export_info.content = md("{}", m.export_message) if m.export_message else Markdown("")
        reviewed, total = rv.progress()
        self.gui_progress_bar.value = 100.0 * reviewed / total if total else 0.0
        self.gui_progress.content = md("Reviewed **{} of {}** in this queue", reviewed, total) + (
            md(" ({} in the run)", len(rv.all_items)) if total != len(rv.all_items) else "")
        it = rv.current
        if it is None:
            self.gui_decision.content = Markdown("_Nothing to review_" + (" with these filters." if rv.all_items else
                                                                          ": no edited observations in this run yet."))
            self.gui_upcoming.content = Markdown("")
            return
        dec = rv.decision(it)
        if dec is None:
            verdict = Markdown("no decision yet")
        else:
            what = md("keeps candidate {}", dec.best) if dec.accepted else Markdown("discards the edit")
            verdict = (Markdown("**HUMAN override**") if dec.source == "human" else md("**{}**", dec.source)) + md(" {}", what)
        self.gui_decision.content = md("**{} / {}** · {} · {} · {}: {}", rv.position + 1, total, it.obs_id, it.factor,
                                       it.camera, verdict)
        lines = []
        start = rv.position
        for n, (item, value, why) in enumerate(rv.ranked[start:start + UPCOMING], start + 1):
            impact = Markdown("") if value is None else md(" — impact {:.2f}", value) + (md(", {}", why) if why else "")
            lines.append(md("**{}** {} · {} · {}{}", n, cell(item.obs_id), cell(item.factor), cell(item.camera), impact))
        self.gui_upcoming.content = Markdown("Next in the queue:  \n") + Markdown("  \n").join(lines)
