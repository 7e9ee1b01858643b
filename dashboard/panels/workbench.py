"""Workbench panel: the observation under review fills the page (a docked panel beside the control
panel; the embedding map is the other view). One-click decisions on the framed camera's edit, each
followed by the next item of the queue; the view itself is ``dashboard/workbench.py``."""
from __future__ import annotations

from ..text import Markdown, md
from ..workbench import PngCache, neighbour_view, render_html, review_view
from .base import Panel

MAX_CANDIDATES = 8
EMPTY_QUEUE = "Nothing to review in this queue (change the filters in the Queue tab)."
EMPTY_RUN = "No edited observations in this run yet: they appear here as the run fills in."


class WorkbenchPanel(Panel):
    key = "workbench"

    def build(self) -> None:
        g = self.gui
        self._cache = PngCache()
        self._nb: dict = {}  # (policy, its arrays, observation, factor) -> neighbour_view()
        self.gui_actions = g.add_button_group("Decide", ("Accept", "Reject", "Skip ▶"),
                                              hint="on the framed camera's edit; then the next item of the queue")
        self.gui_choose = g.add_button_group("Keep", tuple(f"candidate {i}" for i in range(4)),
                                             hint="keep this candidate instead; then the next item of the queue")
        self.gui_note = g.add_markdown(Markdown(""))
        self.gui_view = g.add_html(render_html(None, EMPTY_RUN))

        @self.gui_actions.on_click
        def _(event) -> None:
            v = event.target.value
            if v.startswith("Skip"):
                with self.model.lock:
                    self.model.review.next()
                self.model.select_current_review()
            else:
                self._act("accept" if v == "Accept" else "reject")

        @self.gui_choose.on_click
        def _(event) -> None:
            n = event.target.value.rsplit(" ", 1)[-1]
            if n.isdigit():
                self._act("choose", int(n))

    def _act(self, action: str, index: int | None = None) -> None:
        try:
            self.model.override(action, index, advance=True)
        except Exception as exc:  # e.g. nothing to review, or an index the candidates don't have
            self.gui_note.content = md("⚠ {}", exc)
        else:
            self.gui_note.content = Markdown("")

    def _options(self, it) -> None:
        n = min(len(self.model.store.candidates(it.obs_id, it.factor, it.camera)), MAX_CANDIDATES)
        opts = tuple(f"candidate {i}" for i in range(n)) or ("–",)
        if tuple(self.gui_choose.options) != opts:
            self.gui_choose.options = opts

    def render(self) -> None:
        self._render(compute=False)

    def render_slow(self) -> None:
        """Again with the nominal neighbours (a kNN search: after the page is served)."""
        self._render(compute=True)

    def _render(self, compute: bool) -> None:
        m = self.model
        with m.lock:
            it = m.review.current
            key = None if it is None else (m.current_policy, id(m.data), it.obs_id, it.factor)
        if key is not None and compute and key not in self._nb:
            # the neighbours of this item under this policy's current arrays (a reload makes new ones):
            # the kNN search and image loads run without the model's lock, so decisions are not held up
            self._nb[key] = neighbour_view(m, self._cache, it.factor, it.obs_id)
            while len(self._nb) > 64:
                self._nb.pop(next(iter(self._nb)))
        with m.lock:
            it = m.review.current
            key = None if it is None else (m.current_policy, id(m.data), it.obs_id, it.factor)
            view = review_view(m, self._cache, self._nb.get(key) if key is not None else None)
        if view is None:
            self.gui_view.content = render_html(None, EMPTY_QUEUE if m.review.all_items else EMPTY_RUN)
            return
        self._options(view["item"])
        self.gui_view.content = render_html(view)
