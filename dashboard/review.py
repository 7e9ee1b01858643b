"""Who looks at what: the shared selection and the review of edited observations.

- :class:`Selection` — the selected observation (policy, factor, observation, camera), shared by
  the Review, Neighbours and Embedding map panels.
- :class:`ReviewState` — walks a run store's (observation, factor, camera) items with filters
  (rejected / overridden / flagged only, one factor) and records human accept / reject / choose
  overrides in the store (source "human").
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence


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


class ReviewState:
    """Walks (observation, factor, camera) items of a run store; accept / reject / choose = override.

    ``store`` is a :class:`roboart.core.runstore.RunStore` (``effective_decision``, ``candidates``,
    ``set_override``); ``is_flagged(factor, obs_id)`` says whether the current threshold flags it.
    """

    def __init__(self, store: Any, items: Sequence[ReviewItem],
                 is_flagged: Callable[[str, str], bool] | None = None) -> None:
        self.store = store
        self.all_items = list(items)
        self.is_flagged = is_flagged or (lambda factor, obs: False)
        self.filters = ReviewFilters()
        self.factor: str | None = None  # restrict to one factor (None = all)
        self._visible: list[ReviewItem] = list(self.all_items)
        self.position = 0

    # -- filtering --------------------------------------------------------------------------
    def decision(self, item: ReviewItem) -> Any:
        return self.store.effective_decision(item.obs_id, item.factor, item.camera)

    def set_filters(self, *, rejected_only: bool | None = None, overridden_only: bool | None = None,
                    flagged_only: bool | None = None, factor: str | None | bool = False) -> None:
        f = self.filters
        if rejected_only is not None:
            f.rejected_only = rejected_only
        if overridden_only is not None:
            f.overridden_only = overridden_only
        if flagged_only is not None:
            f.flagged_only = flagged_only
        if factor is not False:
            self.factor = factor or None
        self.refresh()

    def refresh(self) -> None:
        """Re-apply the filters (after an override or a threshold change), keeping the current item."""
        current = self.current
        f = self.filters
        vis = []
        for it in self.all_items:
            if self.factor and it.factor != self.factor:
                continue
            if f.rejected_only or f.overridden_only:
                dec = self.decision(it)
                if f.rejected_only and (dec is None or dec.accepted):
                    continue
                if f.overridden_only and (dec is None or dec.source != "human"):
                    continue
            if f.flagged_only and not self.is_flagged(it.factor, it.obs_id):
                continue
            vis.append(it)
        self._visible = vis
        self.position = vis.index(current) if current in vis else min(self.position, max(len(vis) - 1, 0))

    @property
    def visible(self) -> list[ReviewItem]:
        return self._visible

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
    def accept(self, best: int | None = None, reason: str = "accepted by a human reviewer") -> None:
        it = self._need_current()
        if best is None:
            dec = self.decision(it)
            best = dec.best if dec is not None and dec.best is not None else 0
        self.store.set_override(it.obs_id, it.factor, it.camera, True, int(best), reason)
        self.refresh()

    def reject(self, reason: str = "rejected by a human reviewer") -> None:
        it = self._need_current()
        self.store.set_override(it.obs_id, it.factor, it.camera, False, None, reason)
        self.refresh()

    def choose(self, index: int, reason: str | None = None) -> None:
        self.accept(index, reason or f"candidate {index} chosen by a human reviewer")

    def _need_current(self) -> ReviewItem:
        it = self.current
        if it is None:
            raise LookupError("no observation to review (the filters hide everything)")
        return it
