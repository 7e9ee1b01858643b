"""Reviewing: one :class:`ReviewSession` per reviewer (a browser tab), and the model's review methods.

A session is one reviewer's own queue (a :class:`~roboart.dashboard.review.ReviewState`: position,
filters, order), name and undo list; the decisions themselves live in the run store, shared by
every session, so a decision made in one tab shows in every other at its next render. The model
(``model.py``) holds the default session (``model.session``: what ``model.review`` and
``model.reviewer`` are, for the CLI and the tests) and one per connected browser tab
(``new_session``, made by the app when a tab connects).

Nothing a reviewer decides is lost or replaced silently:

- every decision is a history entry in the store (who, when, what, the value it replaced);
- a decision on an item that already has a human decision (this reviewer's or another's) is not
  recorded at once: the session keeps it as ``pending`` and the page asks "replace?"
  (:meth:`ReviewMixin.confirm_pending` / :meth:`ReviewMixin.cancel_pending`);
- after the queue's last item the session is ``at_end``: the page says so and the decision buttons
  are disabled until the reviewer moves;
- :meth:`ReviewMixin.undo` takes back the session's latest decision (the one before it holds again).
"""
from __future__ import annotations

import getpass
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .queue import Signals, critic_margin
from .review import ReviewItem, ReviewState

ACTIONS = ("accept", "reject", "choose")
DEFAULT_SESSION = "local"


def default_reviewer() -> str:
    """Whom overrides are recorded for until the page says otherwise: $ROBOART_REVIEWER, else the login."""
    try:
        return os.environ.get("ROBOART_REVIEWER") or getpass.getuser()
    except Exception:  # no login name (some containers)
        return "reviewer"


@dataclass
class Pending:
    """A decision waiting for the reviewer's "replace?" (the item has a human decision already)."""

    item: ReviewItem
    action: str
    index: int | None
    advance: bool
    existing: dict[str, Any]  # the override row in effect (who, when, what)


@dataclass
class ReviewSession:
    """One reviewer's queue, name, undo list and the state of their page."""

    key: str
    reviewer: str
    review: ReviewState
    pending: Pending | None = None
    at_end: bool = False  # the last item of the queue was decided: nothing more to decide here
    undo_items: list[ReviewItem] = field(default_factory=list)  # the items this session decided, in order
    note: str = ""  # the outcome of the latest action, shown on the page (plain text)


def decision_words(accepted: bool | None, best: Any) -> str:
    if accepted is None:
        return "no decision"
    return f"keep candidate {best}" if accepted else "reject every candidate"


def action_words(action: str, index: int | None) -> str:
    return {"accept": "accept", "reject": "reject every candidate"}.get(action, f"keep candidate {index}")


class ReviewMixin:
    """The review part of :class:`~roboart.dashboard.model.DashboardModel` (its attributes: store,
    lock, dirty, selection, cameras, thresholds, job_fn, jobs)."""

    # -- sessions -----------------------------------------------------------------------------
    def _init_review(self) -> None:
        self.sessions: dict[str, ReviewSession] = {}
        self.session = self.new_session(DEFAULT_SESSION, default_reviewer())
        self.export_message = ""  # what the last "Export decisions" wrote (or why it could not)

    def new_session(self, key: str, reviewer: str | None = None) -> ReviewSession:
        """A reviewer's own queue (a browser tab's), over the same items, in impact order, at its top."""
        with self.lock:
            base = getattr(self, "session", None)
            items = [] if base is None else base.review.all_items
            rv = ReviewState(self.store, items, self._is_flagged, self._queue_signals, order="impact")
            s = ReviewSession(key, reviewer or default_reviewer(), rv)
            rv.reviewer = s.reviewer
            if items:
                rv.refresh()
            self.sessions[key] = s
            return s

    def drop_session(self, key: str) -> None:
        with self.lock:
            if key != DEFAULT_SESSION:
                self.sessions.pop(key, None)

    @property
    def review(self) -> ReviewState:
        return self.session.review

    @property
    def reviewer(self) -> str:
        return self.session.reviewer

    @reviewer.setter
    def reviewer(self, name: str) -> None:
        self.session.reviewer = name

    def _rebuild_review(self) -> None:
        """Every session's queue over the run's edited cells, each keeping its order, filters and item."""
        cams = self.cameras
        obs = self.store.observation_ids("edit")
        edited = self.store.review_cells()  # only cells that were edited (n_per_factor of the edit set per factor)
        items = [ReviewItem(o, f, c) for f in self.factor_names() for o in obs for c in cams if (o, f, c) in edited]
        for s in list(self.sessions.values()):
            old = s.review
            pos = old.current
            # the queue keeps its order through a reload (an override's re-score): no reshuffle mid-review
            rv = ReviewState(self.store, items, self._is_flagged, self._queue_signals, order=old.order, rank=old.rank)
            rv.filters, rv.factor, rv.reviewer = old.filters, old.factor, s.reviewer
            rv.refresh()
            if pos is not None:
                rv.go_to(pos.obs_id, pos.factor, pos.camera)
            s.review = rv

    def _session(self, session: ReviewSession | None) -> ReviewSession:
        return self.session if session is None else session

    # -- moving through the queue -------------------------------------------------------------
    def move(self, step: str, session: ReviewSession | None = None) -> None:
        """"next" | "prev" | "rerank" in a session's queue (clears its end-of-queue and pending state)."""
        s = self._session(session)
        with self.lock:
            {"next": s.review.next, "prev": s.review.prev, "rerank": s.review.rerank}[step]()
            s.at_end, s.pending = False, None
        self.select_current_review(s)

    def set_queue(self, session: ReviewSession | None = None, order: str | None = None, **filters: Any) -> None:
        """New filters (``ReviewState.set_filters``) or order: the queue opens at its top."""
        s = self._session(session)
        with self.lock:
            if order is not None and order != s.review.order:
                s.review.set_order(order)
            s.review.set_filters(**filters)
            s.at_end, s.pending = False, None
        self.select_current_review(s)

    def select_current_review(self, session: ReviewSession | None = None) -> None:
        it = self._session(session).review.current
        if it is not None:
            self.selection.select(factor=it.factor, obs_id=it.obs_id, camera=it.camera)
        self.dirty.mark("review", "neighbours", "embedding_map", "workbench")

    # -- decisions ----------------------------------------------------------------------------
    def override(self, action: str, index: int | None = None, advance: bool = False,
                 session: ReviewSession | None = None, confirm: bool = False) -> str:
        """accept | reject | choose (with ``index``) on the session's current item: a human override,
        persisted in the run store with the session's reviewer and a history entry. ``advance``: then
        the next item of the queue (at the queue's end: ``at_end``, nothing more to decide).

        Returns "done", or "confirm" when the item already has a human decision and ``confirm`` is
        not given: nothing is recorded, the session keeps the decision as ``pending`` (the page asks).
        With a pipeline attached (``job_fn``) the factor is then re-scored in the background.
        """
        if action not in ACTIONS:
            raise ValueError(f"unknown review action {action!r}; expected one of {', '.join(ACTIONS)}")
        s = self._session(session)
        with self.lock:
            item = s.review.current
            if item is None:
                raise LookupError("no observation to review (the filters hide everything)")
            if s.at_end and not confirm:
                raise LookupError("the end of this queue: every item is decided (move back to change one)")
            existing = self.store.override_record(item.obs_id, item.factor, item.camera)
            if existing is not None and not confirm:
                s.pending = Pending(item, action, index, advance, existing)
                s.note = ""
                self.dirty.mark("review", "workbench")
                return "confirm"
            s.pending = None
            s.review.reviewer = s.reviewer
            nxt = s.review.next_after(item) if advance else None
            if action == "accept":
                s.review.accept(index)
            elif action == "reject":
                s.review.reject()
            else:
                s.review.choose(int(index or 0))
            s.undo_items.append(item)
            s.note = f"Recorded: {action_words(action, index)} on {item.obs_id} · {item.factor} · {item.camera}."
            if advance:
                if nxt is not None and nxt in s.review.visible:
                    s.review.go_to(nxt.obs_id, nxt.factor, nxt.camera)
                else:
                    s.at_end = True
        self._fates = None
        if advance:
            self.select_current_review(s)
        self.schedule_audit()
        self.dirty.mark("review", "status", "workbench", "factors", "threshold")
        if self.job_fn is not None:
            self.apply_overrides(item.factor)
        return "done"

    def confirm_pending(self, session: ReviewSession | None = None) -> str:
        """The reviewer said "replace": the pending decision is recorded (on the item it was made on)."""
        s = self._session(session)
        with self.lock:
            p = s.pending
            if p is None:
                return "done"
            s.review.go_to(p.item.obs_id, p.item.factor, p.item.camera)
            s.at_end = False
        return self.override(p.action, p.index, p.advance, session=s, confirm=True)

    def cancel_pending(self, session: ReviewSession | None = None) -> None:
        s = self._session(session)
        s.pending = None
        s.note = "Kept the decision already made."
        self.dirty.mark("review", "workbench")

    def undo(self, session: ReviewSession | None = None) -> ReviewItem | None:
        """Take back the session's latest decision still in effect: the one before it (or the critic's)
        holds again, the undo is a history entry, and the queue goes back to that item."""
        s = self._session(session)
        with self.lock:
            while s.undo_items:
                item = s.undo_items.pop()
                after = self.store.undo_override(item.obs_id, item.factor, item.camera, reviewer=s.reviewer)
                if after is None:
                    continue
                s.review.refresh()
                s.review.go_to(item.obs_id, item.factor, item.camera)
                s.at_end, s.pending = False, None
                now = decision_words(after.get("accepted"), after.get("best"))
                s.note = f"Undone on {item.obs_id} · {item.factor} · {item.camera}: now {after.get('source')} {now}."
                break
            else:
                s.note = "Nothing to undo (this tab has made no decision that is still in effect)."
                self.dirty.mark("review", "workbench")
                return None
        self._fates = None
        self.select_current_review(s)
        self.schedule_audit()
        self.dirty.mark("review", "status", "workbench", "factors", "threshold")
        if self.job_fn is not None:
            self.apply_overrides(item.factor)
        return item

    def edit_fates(self) -> dict:
        """Every edit's fate per factor and camera (``core/fates.py``), cached until the store changes
        here (a reload, a decision, an undo)."""
        cached = getattr(self, "_fates", None)
        if cached is None:
            from roboart.core.fates import edit_fates

            cached = self._fates = edit_fates(self.store)
        return cached

    def set_reviewer(self, name: str, session: ReviewSession | None = None) -> None:
        s = self._session(session)
        s.reviewer = name.strip() or default_reviewer()
        s.review.reviewer = s.reviewer
        self.dirty.mark("review")

    def export_decisions(self) -> tuple[Any, Any, int]:
        """Every human decision of the run, with its history, into RUN/decisions.json and RUN/decisions.csv
        (for ``roboart run CONFIG --import-decisions``); the outcome is kept in ``export_message``."""
        from roboart.core.review_decisions import write_decisions

        try:
            j, c, n = write_decisions(self.store)
        except Exception as exc:
            self.export_message = f"Decisions could not be exported: {exc}"
            self.dirty.mark("review")
            raise
        self.export_message = (f"Exported {n} human decision(s) at {time.strftime('%H:%M:%S')}: {j} and {c} "
                               f"(roboart run CONFIG --out RUN --import-decisions {j.name})")
        self.dirty.mark("review")
        return j, c, n

    # -- the queue's order --------------------------------------------------------------------
    def _queue_signals(self, items: list[ReviewItem], cells: dict) -> dict[ReviewItem, Signals]:
        """Each item's impact signals (dashboard/queue.py) from every policy's scores, τ and intervals."""
        per_policy = []
        widths: dict[str, float] = {}
        for th in list(self.thresholds.values()):
            if th.predictions is None or not math.isfinite(th.tau):
                continue
            sigma = float(np.std(th.data.val_scores)) if len(th.data.val_scores) > 1 else 0.0
            scores = {f: dict(zip(fd.obs_ids, fd.scores.tolist())) for f, fd in th.data.factors.items()}
            per_policy.append((th.tau, sigma or 1.0, scores))
            for f, fp in th.predictions.factors.items():
                if fp.ci_low is not None and fp.ci_high is not None:
                    widths[f] = max(widths.get(f, 0.0), fp.ci_high - fp.ci_low)
        out = {}
        for it in items:
            cell = cells.get((it.obs_id, it.factor, it.camera)) or {}
            crit, ov = cell.get("critic"), cell.get("override")
            kept = bool(ov["accepted"]) if ov is not None else bool(crit is not None and crit.accepted)
            dist, flags = None, set()
            for tau, sigma, scores in per_policy:
                s = scores.get(it.factor, {}).get(it.obs_id)
                if s is None:
                    continue
                flags.add(s > tau)
                d = abs(s - tau) / sigma
                dist = d if dist is None else min(dist, d)
            margin = None if crit is None else critic_margin(crit.checks, crit.best if crit.accepted else None)
            out[it] = Signals(tau_distance=dist if kept else None, critic_margin=margin,
                              policies_disagree=len(flags) > 1, interval_width=widths.get(it.factor),
                              reviewed=ov is not None)
        return out

    def apply_overrides(self, factor_name: str) -> Any:
        """Re-run one factor through the (cached) pipeline so that human overrides count."""
        factor = self.store.factor(factor_name)
        if factor is None or self.job_fn is None:
            return None
        fn: Callable[..., Any] = self.job_fn

        def work(on_progress: Callable[..., None]) -> None:
            fn(self, factor, on_progress)

        return self.jobs.submit(f"{factor_name} (overrides)", work, on_done=lambda _s: self.reload())
