"""Assemble: the edited observations of a factor that every camera's decision accepted.

The effective decision of an (observation, factor, camera) is a human override if there is one
(the dashboard records them), else the critic's. An observation is kept only if every camera has
an accepted candidate; the store alone is read (no backend runs here).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

from ..factors import Factor
from ..observations import Instruction


@dataclass
class FactorAssembly:
    """The edited observations of one factor that every camera's decision accepted."""

    factor: str
    kept: list[tuple[int, dict[str, str]]]  # (index in the edit set, {camera: candidate blob})
    n_discarded: int = 0
    n_critic_failures: int = 0
    n_missing: int = 0  # not edited (yet), e.g. an edit failure


class AssembleStage:
    """Pipeline method ``assemble`` (uses the edit stage's cache keys)."""

    def assemble(self, factor: Factor, indices: Sequence[int] | None = None) -> FactorAssembly:
        """The factor's kept edited observations (override > critic), from the store only
        (``indices``: of these observations of the edit subset only)."""
        s = self.observation_set("edit")
        asm = FactorAssembly(factor.name, [])
        for i in (self.edit_indices() if indices is None else indices):
            ins = Instruction.from_json(s.data.entry(i).get("instruction"))
            chosen: dict[str, str] = {}
            status = "kept"
            for cam in s.data.cameras:
                key, _ = self.edit_key(factor, i, cam)
                cands = self.store.find_edit(key, touch=False)
                if cands is None:
                    status = "missing"
                    break
                oid = s.data.ids[i]
                decision = self.store.override_for(oid, factor.name, cam, key)
                if decision is None:
                    ctx = self._context(factor, cam, ins)
                    decision = self.store.find_decision(
                        self.critique_key(factor, i, cam, key, [h for _, h, _ in cands], ctx), touch=False)
                if decision is None or decision.source == "critic-failure":
                    status = "failure"
                    break
                if not decision.accepted or decision.best is None or not 0 <= decision.best < len(cands):
                    status = "discarded"
                    break
                chosen[cam] = cands[decision.best][1]
            if status == "kept":
                asm.kept.append((i, chosen))
            elif status == "missing":
                asm.n_missing += 1
                asm.n_discarded += 1
            else:
                asm.n_discarded += 1
                asm.n_critic_failures += status == "failure"
        return asm
