"""Review panel: per observation and camera, the original, the candidates, the critic's choice
and reasoning; accept / reject / choose another (a human override, persisted and shown as
human); previous / next; filters (rejected only, overridden only, flagged only)."""
from __future__ import annotations

from ..text import plain
from .base import Panel, blank, fmt, montage

MAX_CANDIDATES = 8


class ReviewPanel(Panel):
    key = "review"

    def build(self) -> None:
        g = self.gui
        with g.add_folder("Filters"):
            self.gui_factor = g.add_dropdown("Factor", ("all",), initial_value="all")
            self.gui_rejected = g.add_checkbox("Rejected only", False)
            self.gui_overridden = g.add_checkbox("Overridden only", False)
            self.gui_flagged = g.add_checkbox("Flagged only", False, hint="score above tau for the current policy")
        self.gui_nav = g.add_button_group("Navigate", ("◀ Previous", "Next ▶"))
        self.gui_where = g.add_markdown("")
        self.gui_decision = g.add_markdown("")
        self.gui_actions = g.add_button_group("Decision", ("Accept", "Reject"))
        self.gui_choose = g.add_button_group("Choose candidate", tuple(str(i) for i in range(4)))
        self.gui_images = g.add_image(blank(), label="original and candidates (framed: the kept one)",
                                      format="png")

        def filt(event) -> None:
            if event.client is None:
                return
            with self.model.lock:
                factor = self.gui_factor.value
                self.model.review.set_filters(rejected_only=self.gui_rejected.value,
                                              overridden_only=self.gui_overridden.value,
                                              flagged_only=self.gui_flagged.value,
                                              factor=None if factor == "all" else factor)
            self.model.select_current_review()

        for h in (self.gui_factor, self.gui_rejected, self.gui_overridden, self.gui_flagged):
            h.on_update(filt)

        @self.gui_nav.on_click
        def _(event) -> None:
            with self.model.lock:
                (self.model.review.prev if event.target.value.startswith("◀") else self.model.review.next)()
            self.model.select_current_review()

        @self.gui_actions.on_click
        def _(event) -> None:
            self._act("accept" if event.target.value == "Accept" else "reject")

        @self.gui_choose.on_click
        def _(event) -> None:
            if event.target.value.isdigit():
                self._act("choose", int(event.target.value))

    def _act(self, action: str, index: int | None = None) -> None:
        try:
            self.model.override(action, index)
        except Exception as exc:  # e.g. nothing to review, or an index the candidates don't have
            self.gui_decision.content = f"⚠ {plain(exc)}"

    def render(self) -> None:
        m = self.model
        rv = m.review
        options = ("all",) + tuple(m.factor_names())
        if tuple(self.gui_factor.options) != options:
            self.gui_factor.options = options
        f = rv.filters
        for h, v in ((self.gui_rejected, f.rejected_only), (self.gui_overridden, f.overridden_only),
                     (self.gui_flagged, f.flagged_only)):
            if h.value != v:
                h.value = v
        want = rv.factor or "all"
        if self.gui_factor.value != want and want in options:
            self.gui_factor.value = want
        it = rv.current
        if it is None:
            self.gui_where.content = ("_Nothing to review_" + (" with these filters." if rv.all_items else
                                                              ": no edited observations in this run yet."))
            self.gui_decision.content = ""
            self.gui_images.visible = False
            return
        self.gui_where.content = (f"**{rv.position + 1} / {len(rv.visible)}** · observation **{plain(it.obs_id)}** · "
                                  f"factor **{plain(it.factor)}** · camera **{plain(it.camera)}**")
        dec = rv.decision(it)
        crit = m.store.critic_decision(it.obs_id, it.factor, it.camera)
        th = m.threshold
        score = th.data.score(it.factor, it.obs_id) if th is not None and it.factor in th.data.factors else None
        score_txt = ("not kept, so not scored" if score is None else
                     f"score {fmt(score, 4)} vs τ {fmt(th.tau, 4)}: "
                     f"**{'ANOMALOUS' if score > th.tau else 'nominal'}** ({plain(th.data.name)})")
        if dec is None:
            verdict = "_no decision yet_"
        else:
            what = f"accepted candidate {plain(dec.best)}" if dec.accepted else "rejected all candidates"
            who = "**HUMAN override**" if dec.source == "human" else f"**{plain(dec.source)}**"
            verdict = f"{who}: **{what}**  \n{plain(dec.reasoning)}"
        if dec is not None and dec.source == "human" and crit is not None:
            verdict += (f"  \n_critic said: {'accept ' + plain(crit.best) if crit.accepted else 'reject'} — "
                        f"{plain(crit.reasoning)}_")
        self.gui_decision.content = f"{verdict}  \n{score_txt}"
        orig = m.original(it.obs_id, it.camera)
        cands = m.candidate_images(it)[:MAX_CANDIDATES]
        opts = tuple(str(i) for i in range(len(cands))) or ("–",)
        if tuple(self.gui_choose.options) != opts:
            self.gui_choose.options = opts
        best = dec.best if dec is not None and dec.accepted else None
        human = dec is not None and dec.source == "human"
        imgs = [orig if orig is not None else blank()] + cands
        labels = ["original"] + [f"{i}" + (" kept (human)" if human and best == i else " kept" if best == i else "")
                                 for i in range(len(cands))]
        self.gui_images.visible = True
        self.gui_images.image = montage(imgs, labels, None if best is None else best + 1,
                                        color=(230, 120, 0) if human else (40, 170, 60))
