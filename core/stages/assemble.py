"""Assemble: the edited observations of a factor that every camera's decision accepted.

The effective decision of an (observation, factor, camera) is a human override if there is one
(the dashboard records them), else the critic's. An observation is kept only if every camera has
an accepted candidate; the store alone is read (no backend runs here).

Inputs: the run context (its store: the human overrides), the sets stage (the edit set and subset)
and the edit stage (each cell's stored edit and critic verdict); a factor, optionally which
observations of the subset. Output: its :class:`FactorAssembly`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from ..factors import Factor
from .context import RunContext
from .edit import EditStage
from .sets import SetsStage


@dataclass
class FactorAssembly:
    """The edited observations of one factor that every camera's decision accepted."""

    factor: str
    kept: list[tuple[int, dict[str, str]]]  # (index in the edit set, {camera: candidate blob})
    n_discarded: int = 0
    n_critic_failures: int = 0
    n_missing: int = 0  # not edited (yet), e.g. an edit failure


class AssembleStage:
    """``assemble``: a factor's kept edited observations (module docstring)."""

    def __init__(self, ctx: RunContext, sets: SetsStage, edits: EditStage) -> None:
        self.store, self.sets, self.edits = ctx.store, sets, edits

    def assemble(self, factor: Factor, indices: Sequence[int] | None = None) -> FactorAssembly:
        """The factor's kept edited observations (override > critic), from the store only
        (``indices``: of these observations of the edit subset only)."""
        s = self.sets.observation_set("edit")
        asm = FactorAssembly(factor.name, [])
        indices = self.sets.edit_indices() if indices is None else indices
        records = self.edits.cell_records(factor, [(i, cam) for i in indices for cam in s.data.cameras])
        overrides = self.store.overrides_in_effect(factor.name)
        for i in indices:
            chosen: dict[str, str] = {}
            status = "kept"
            for cam in s.data.cameras:
                key, blobs, decision = records[(i, cam)]
                if blobs is None:
                    status = "missing"
                    break
                made_on, human = overrides.get((s.data.ids[i], cam), (None, None))
                if human is not None and (made_on is None or made_on == key):  # made on these candidates
                    decision = human
                if decision is None or decision.source == "critic-failure":
                    status = "failure"
                    break
                if not decision.accepted or decision.best is None or not 0 <= decision.best < len(blobs):
                    status = "discarded"
                    break
                chosen[cam] = blobs[decision.best]
            if status == "kept":
                asm.kept.append((i, chosen))
            elif status == "missing":
                asm.n_missing += 1
                asm.n_discarded += 1
            else:
                asm.n_discarded += 1
                asm.n_critic_failures += status == "failure"
        return asm
