"""Who looks at what: the shared selection and the review of edited observations.

- :class:`Selection` — the selected observation (policy, factor, observation, camera), shared by
  the Review, Neighbours and Embedding map panels.
- :class:`ReviewState` — the review queue: a run store's (observation, factor, camera) items with
  filters (factor, camera, status; the older rejected / overridden / flagged only), in the run's
  order or by impact (``dashboard/queue.py``: the decisions that can change a prediction most
  first), with progress ("reviewed 37 of 120"), and human accept / reject / choose overrides
  recorded in the store (source "human", with the reviewer's name).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

from .queue import order_by_impact

# the queue's status filter: every item, those without a human decision yet, those with one, those
# whose decision (human, else critic) keeps / discards the edit, those the threshold flags
STATUSES = ("all", "to review", "reviewed", "kept", "discarded", "flagged")
ORDERS = ("impact", "run")


@dataclass
class Selection:
    """The selected observation, shared by the Review, Neighbours and Embedding map panels."""

    policy: str | None = None
    factor: str | None = None
    obs_id: str | None = None
    camera: str | None = None

    def select(self, *, policy: str | None = None, factor: str | None = None, obs_id: str | None = None,
               camera: str | None = None) -> bool:
        new = (policy or self.policy, factor or self.factor, obs_id or self.obs_id, camera or self.camera)
        changed = new != (self.policy, self.factor, self.obs_id, self.camera)
        self.policy, self.factor, self.obs_id, self.camera = new
        return changed


@dataclass(frozen=True)
class ReviewItem:
    obs_id: str
    factor: str
    camera: str


@dataclass
class ReviewFilters:
    rejected_only: bool = False
    overridden_only: bool = False
    flagged_only: bool = False
    camera: str | None = None  # one camera (None = all)
    status: str = "all"  # one of STATUSES


class ReviewState:
    """The review queue over (observation, factor, camera) items of a run store; accept / reject /
    choose = a human override.

    ``store`` is a :class:`roboart.core.runstore.RunStore` (``effective_decision``, ``candidates``,
    ``set_override``, ``review_cells``); ``is_flagged(factor, obs_id)`` says whether the current
    threshold flags it; ``signals(items, cells)`` gives each item's :class:`~roboart.dashboard.queue.Signals`
    for the impact order (without it, or with ``order = "run"``, the queue keeps the run's order).
    """

    def __init__(self, store: Any, items: Sequence[ReviewItem],
                 is_flagged: Callable[[str, str], bool] | None = None,
                 signals: Callable[[list[ReviewItem], dict], dict] | None = None, order: str = "run",
                 rank: dict | None = None) -> None:
        self.store = store
        self.all_items = list(items)
        self.is_flagged = is_flagged or (lambda factor, obs: False)
        self.signals = signals
        self.order = order
        self.reviewer: str | None = None  # who the overrides are recorded for
        self.filters = ReviewFilters()
        self.factor: str | None = None  # restrict to one factor (None = all)
        self._visible: list[ReviewItem] = list(self.all_items)
        self.ranked: list[tuple[ReviewItem, float | None, str]] = [(it, None, "") for it in self.all_items]
        self.cells: dict[tuple[str, str, str], dict] = {}
        self.position = 0
        self._ordered = order == "run"  # else: the first refresh() orders it, and the queue starts at its top
        # item -> (rank, impact, why) as last ordered by impact: kept while the queue is worked through
        # (a decision, or its re-score, does not reshuffle it), re-made by rerank() or a new order
        self._rank: dict[ReviewItem, tuple[int, float, str]] | None = rank

    # -- filtering --------------------------------------------------------------------------
    def decision(self, item: ReviewItem) -> Any:
        return self.store.effective_decision(item.obs_id, item.factor, item.camera)

    def set_filters(self, *, rejected_only: bool | None = None, overridden_only: bool | None = None,
                    flagged_only: bool | None = None, factor: str | None | bool = False,
                    camera: str | None | bool = False, status: str | None = None) -> None:
        f = self.filters
        if rejected_only is not None:
            f.rejected_only = rejected_only
        if overridden_only is not None:
            f.overridden_only = overridden_only
        if flagged_only is not None:
            f.flagged_only = flagged_only
        if factor is not False:
            self.factor = factor or None
        if camera is not False:
            f.camera = camera or None
        if status is not None:
            if status not in STATUSES:
                raise ValueError(f"unknown status {status!r}; expected one of {', '.join(STATUSES)}")
            f.status = status
        self.refresh(top=True)  # a new queue opens at its top (not at the old position, clamped)

    def set_order(self, order: str) -> None:
        if order not in ORDERS:
            raise ValueError(f"unknown order {order!r}; expected one of {', '.join(ORDERS)}")
        self.order = order
        self.refresh(rerank=True, top=True)

    def rerank(self) -> None:
        """Order the queue by impact anew (after threshold changes or many decisions)."""
        self.refresh(rerank=True)

    @property
    def rank(self) -> dict | None:
        return self._rank

    def _cell_state(self, it: ReviewItem) -> tuple[bool | None, bool]:
        """(does the decision keep the edit (None: no decision), is it a human one) from the cells."""
        cell = self.cells.get((it.obs_id, it.factor, it.camera))
        if cell is None:
            dec = self.decision(it)
            return (None if dec is None else bool(dec.accepted)), bool(dec is not None and dec.source == "human")
        if cell["override"] is not None:
            return bool(cell["override"]["accepted"]), True
        crit = cell["critic"]
        return (None if crit is None else bool(crit.accepted)), False

    def _shown(self, it: ReviewItem) -> bool:
        f = self.filters
        if self.factor and it.factor != self.factor:
            return False
        if f.camera and it.camera != f.camera:
            return False
        kept, human = self._cell_state(it)
        if f.rejected_only and kept is not False:
            return False
        if f.overridden_only and not human:
            return False
        status = f.status
        if (status == "to review" and human) or (status == "reviewed" and not human) or \
                (status == "kept" and kept is not True) or (status == "discarded" and kept is not False):
            return False
        if (f.flagged_only or status == "flagged") and not self.is_flagged(it.factor, it.obs_id):
            return False
        return True

    def refresh(self, rerank: bool = False, top: bool = False, reload: bool = True) -> None:
        """Re-apply the filters (after an override or a threshold change), keeping the current item
        and the impact order it was given (``rerank``: order every item anew; ``top``: start at the
        queue's first item; ``reload``: read every cell from the run store again, else the cells as
        :meth:`_note_override` keeps them). Items that arrive later (a factor filled in the background)
        are ordered among themselves and queued after the others, so the item under review keeps its place."""
        current = self.current if self._ordered and not top else None  # a new queue starts at its top
        if current is None:
            self.position = 0
        self._ordered = True
        cells = getattr(self.store, "review_cells", None)
        if reload or not self.cells:
            self.cells = cells() if callable(cells) else {}
        items = self.all_items
        if self.order == "impact" and self.signals is not None:
            new = [] if self._rank is None else [it for it in items if it not in self._rank]
            if rerank or self._rank is None:
                ranked = order_by_impact(items, self.signals(items, self.cells))
                self._rank = {it: (i, value, why) for i, (it, value, why) in enumerate(ranked)}
            elif new:
                start = len(self._rank)
                ranked = order_by_impact(new, self.signals(new, self.cells))
                self._rank.update({it: (start + i, value, why) for i, (it, value, why) in enumerate(ranked)})
            rank = self._rank
            items = sorted(items, key=lambda it: rank[it][0])
            self.ranked = [(it, rank[it][1], rank[it][2]) for it in items if self._shown(it)]
        else:
            self.ranked = [(it, None, "") for it in items if self._shown(it)]
        vis = [it for it, _v, _w in self.ranked]
        self._visible = vis
        self.position = vis.index(current) if current in vis else min(self.position, max(len(vis) - 1, 0))

    @property
    def visible(self) -> list[ReviewItem]:
        return self._visible

    def progress(self) -> tuple[int, int]:
        """(items of the queue with a human decision, items in the queue)."""
        return sum(1 for it in self._visible if self._cell_state(it)[1]), len(self._visible)

    def impact_of(self, item: ReviewItem | None) -> tuple[float | None, str]:
        for it, value, why in self.ranked:
            if it == item:
                return value, why
        return None, ""

    @property
    def current(self) -> ReviewItem | None:
        return self._visible[self.position] if self._visible else None

    # -- navigation -------------------------------------------------------------------------
    def next(self) -> ReviewItem | None:
        if self._visible:
            self.position = (self.position + 1) % len(self._visible)
        return self.current

    def prev(self) -> ReviewItem | None:
        if self._visible:
            self.position = (self.position - 1) % len(self._visible)
        return self.current

    def next_after(self, item: ReviewItem | None) -> ReviewItem | None:
        """The item after ``item`` in the queue (None at its end)."""
        if item not in self._visible:
            return None
        i = self._visible.index(item)
        return self._visible[i + 1] if i + 1 < len(self._visible) else None

    def go_to(self, obs_id: str, factor: str | None = None, camera: str | None = None) -> bool:
        """Jump to an item (e.g. a point clicked in the embedding map); clears filters that hide it."""
        def match(it: ReviewItem) -> bool:
            return it.obs_id == obs_id and (factor is None or it.factor == factor) and \
                (camera is None or it.camera == camera)

        for _ in range(2):
            for i, it in enumerate(self._visible):
                if match(it):
                    self.position = i
                    return True
            if not any(match(it) for it in self.all_items):
                return False
            self.filters = ReviewFilters()
            self.factor = None
            self.refresh()
        return False

    # -- overrides (persisted in the run store, marked human) -------------------------------
    def accept(self, best: int | None = None, reason: str = "accepted by a human reviewer",
               action: str = "accept") -> None:
        it = self._need_current()
        if best is None:
            dec = self.decision(it)
            best = dec.best if dec is not None and dec.best is not None else 0
        self.store.set_override(it.obs_id, it.factor, it.camera, True, int(best), reason, reviewer=self.reviewer,
                                action=action)
        self.refresh(reload=not self._note_override(it))

    def reject(self, reason: str = "rejected by a human reviewer") -> None:
        it = self._need_current()
        self.store.set_override(it.obs_id, it.factor, it.camera, False, None, reason, reviewer=self.reviewer,
                                action="reject")
        self.refresh(reload=not self._note_override(it))

    def _note_override(self, it: ReviewItem) -> bool:
        """Put the cell's new override into the cells kept (one query, not all of them again: with
        many reviewers at once a full re-read per decision was most of a decision's time)."""
        cell = self.cells.get((it.obs_id, it.factor, it.camera))
        record = getattr(self.store, "override_record", None)
        if cell is None or not callable(record):
            return False
        cell["override"] = record(it.obs_id, it.factor, it.camera, cell.get("edit_key"))
        return True

    def choose(self, index: int, reason: str | None = None) -> None:
        self.accept(index, reason or f"candidate {index} chosen by a human reviewer", action="choose")

    def _need_current(self) -> ReviewItem:
        it = self.current
        if it is None:
            raise LookupError("no observation to review (the filters hide everything)")
        return it
