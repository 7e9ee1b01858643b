"""Workbench panel: the observation under review fills the page (a docked panel beside the control
panel; the embedding map is the other view). One-click decisions on the framed camera's edit, each
followed by the next item of the queue; the view itself is ``dashboard/workbench.py``.

Each browser tab has its own (the app builds one per client, on that tab's review session):
its queue position, its reviewer, its keyboard shortcuts (``a`` accept, ``r`` reject, ``1``–``4``
keep candidate 0–3 of the framed camera, ``s`` skip, ``←`` / ``→`` move, ``Ctrl+Z`` undo). A decision
on an item that already has a human decision asks first ("Replace?"); at the end of the queue the
page says so and the decision buttons are disabled.
"""
from __future__ import annotations

from ..reviewing import action_words, decision_words
from ..text import Markdown, md, plain
from ..workbench import PngCache, neighbour_view, render_html, review_view
from .base import Panel

MAX_CANDIDATES = 8
HOTKEY_CANDIDATES = 4  # 1..4 keep candidate 0..3 of the framed camera
EMPTY_QUEUE = "Nothing to review in this queue (change the filters in the Queue tab)."
EMPTY_RUN = "No edited observations in this run yet: they appear here as the run fills in."
# keyboard review, as annotation tools do: (label, hotkey, modifier, what it does)
SHORTCUTS = (("Accept the framed edit", "A", None, ("accept",)), ("Reject the framed edit", "R", None, ("reject",)),
             ("Skip to the next item", "S", None, ("move", "next")), ("Next item", "arrowright", None, ("move", "next")),
             ("Previous item", "arrowleft", None, ("move", "prev")), ("Undo my last decision", "Z", "cmd/ctrl", ("undo",)),
             ) + tuple((f"Keep candidate {i}", str(i + 1), None, ("choose", i)) for i in range(HOTKEY_CANDIDATES))


def audit_command(run_dir, item) -> str:
    """The command that opens this observation's audit (Rerun's web viewer, served from this machine)."""
    return f"roboart audit {run_dir} --observation {item.obs_id} --factor {item.factor} --web"


class WorkbenchPanel(Panel):
    key = "workbench"
    session = None  # the browser tab's ReviewSession (the app sets it); None: the model's default one
    client = None  # the tab's viser ClientHandle: its keyboard shortcuts (None: no shortcuts)

    @property
    def s(self):
        return self.session if self.session is not None else self.model.session

    def build(self) -> None:
        g = self.gui
        self._cache = PngCache()
        self._nb: dict = {}  # (policy, its arrays, observation, factor) -> neighbour_view()
        keys = "Keys: a accept, r reject, 1-4 keep candidate 0-3, s skip, ←/→ move, Ctrl+Z undo"
        # two buttons, not a button group: viser's button groups cannot be disabled
        self.gui_accept = g.add_button("Accept", disabled=True, color="green",
                                       hint=f"keep the framed camera's edit; then the next item. {keys}")
        self.gui_reject = g.add_button("Reject", disabled=True, color="red",
                                       hint=f"discard the framed camera's edit; then the next item. {keys}")
        self.gui_move = g.add_button_group("Move", ("◀ Back", "Skip ▶", "Undo"),
                                           hint="previous / next item of the queue; undo this tab's last decision")
        self.gui_choose = g.add_button_group("Keep", tuple(f"candidate {i}" for i in range(4)), visible=False,
                                             hint="keep this candidate of the framed camera instead; then the next item")
        self.gui_confirm_note = g.add_markdown(Markdown(""), visible=False)
        self.gui_confirm = g.add_button_group("Replace?", ("Replace it", "Keep the earlier one"), visible=False)
        self.gui_note = g.add_markdown(Markdown(""))
        self.gui_view = g.add_html(render_html(None, EMPTY_RUN))
        self.gui_audit = g.add_markdown(Markdown(""))

        self.gui_accept.on_click(lambda _e: self._do(("accept",)))
        self.gui_reject.on_click(lambda _e: self._do(("reject",)))

        @self.gui_move.on_click
        def _(event) -> None:
            v = event.target.value
            self._do(("undo",) if v == "Undo" else ("move", "prev" if v.startswith("◀") else "next"))

        @self.gui_choose.on_click
        def _(event) -> None:
            n = event.target.value.rsplit(" ", 1)[-1]
            if n.isdigit():
                self._do(("choose", int(n)))

        @self.gui_confirm.on_click
        def _(event) -> None:
            self._do(("confirm",) if event.target.value.startswith("Replace") else ("cancel",))

        if self.client is not None:
            for label, key, modifier, what in SHORTCUTS:
                cmd = g.add_command(label, hotkey=key, modifier=modifier)
                cmd.on_trigger(lambda _e, w=what: self._do(w))

    def _act(self, action: str, index: int | None = None) -> None:
        """accept | reject | choose (with ``index``), as the buttons do."""
        self._do((action,) if index is None else (action, index))

    def _do(self, what: tuple) -> None:
        """One action of the page or a shortcut (the model records it; the note says what happened)."""
        m, s = self.model, self.s
        try:
            if what[0] == "move":
                m.move(what[1], s)
            elif what[0] == "undo":
                m.undo(s)
            elif what[0] == "confirm":
                m.confirm_pending(s)
            elif what[0] == "cancel":
                m.cancel_pending(s)
            else:
                index = what[1] if len(what) > 1 else None
                if what[0] == "choose" and (s.review.current is None or index >= len(
                        m.store.candidates(s.review.current.obs_id, s.review.current.factor, s.review.current.camera))):
                    raise LookupError(f"this edit has no candidate {index}")
                m.override(what[0], index, advance=True, session=s)
        except Exception as exc:  # e.g. nothing to review, or an index the candidates don't have
            s.note = f"⚠ {exc}"
            m.dirty.mark("workbench")
        else:
            m.dirty.mark("workbench")

    def _options(self, it) -> None:
        n = min(len(self.model.store.candidates(it.obs_id, it.factor, it.camera)), MAX_CANDIDATES)
        opts = tuple(f"candidate {i}" for i in range(n)) or ("–",)
        if tuple(self.gui_choose.options) != opts:
            self.gui_choose.options = opts
        label = f"Keep ({it.camera})"  # which camera's candidate a click keeps
        if self.gui_choose.label != label:
            self.gui_choose.label = label

    def _controls(self, it, view) -> None:
        """Buttons enabled only where a decision can be made; the "Replace?" question when one waits."""
        s = self.s
        p = s.pending
        can_decide = it is not None and not s.at_end and p is None
        self.gui_accept.disabled = self.gui_reject.disabled = not can_decide
        self.gui_choose.visible = can_decide  # (button groups cannot be disabled: hidden instead)
        if p is not None:
            ex = p.existing
            self.gui_confirm_note.content = md(
                "**{} · {} · {} already has a human decision**: {} chose to {} ({}). Replace it with **{}**?",
                p.item.obs_id, p.item.factor, p.item.camera, ex.get("reviewer") or "someone",
                decision_words(ex.get("accepted"), ex.get("best")), str(ex.get("created_at") or "")[:19],
                action_words(p.action, p.index))
        self.gui_confirm_note.visible = self.gui_confirm.visible = p is not None
        if s.at_end:
            reviewed, total = s.review.progress()
            self.gui_note.content = md("**End of this queue**: reviewed {} of {}. Nothing more to decide here: "
                                       "go back (◀ Back, ←) to change a decision, Undo, or change the filters in "
                                       "the Queue tab.", reviewed, total)
        else:
            self.gui_note.content = md("{}", s.note)

    def render(self) -> None:
        self._render(compute=False)

    def render_slow(self) -> None:
        """Again with the nominal neighbours (a kNN search: after the page is served)."""
        self._render(compute=True)

    def _render(self, compute: bool) -> None:
        m = self.model
        with m.lock:
            it = self.s.review.current
            key = None if it is None else (m.current_policy, id(m.data), it.obs_id, it.factor)
        if key is not None and compute and key not in self._nb:
            # the neighbours of this item under this policy's current arrays (a reload makes new ones):
            # the kNN search and image loads run without the model's lock, so decisions are not held up
            self._nb[key] = neighbour_view(m, self._cache, it.factor, it.obs_id)
            while len(self._nb) > 64:
                self._nb.pop(next(iter(self._nb)))
        with m.lock:
            it = self.s.review.current
            key = None if it is None else (m.current_policy, id(m.data), it.obs_id, it.factor)
            view = review_view(m, self._cache, self._nb.get(key) if key is not None else None, session=self.s)
        if view is None:
            self._controls(None, None)
            self.gui_view.content = render_html(None, EMPTY_QUEUE if self.s.review.all_items else EMPTY_RUN)
            self.gui_audit.content = Markdown("")
            return
        self._controls(it, view)
        self._options(view["item"])
        self.gui_view.content = render_html(view)
        self.gui_audit.content = md("**Open in audit** (Rerun, served from this machine; prints the URL to open):  \n{}",
                                    plain(audit_command(m.store.root, view["item"]), one_line=True))
