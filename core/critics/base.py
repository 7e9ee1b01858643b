"""The critic contract: original + candidates + short instruction -> accepted?, best index, reasoning."""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..registry import Registry


@dataclass
class Decision:
    """A critic's (or a human's) verdict on one observation x camera x factor."""

    accepted: bool
    best: int | None  # index into the candidates, None when rejected
    reasoning: str
    source: str = "critic"  # "critic" | "human" | "critic-failure"
    # Structured verdict, one list per candidate (index = candidate index) of measured checks:
    # {"name", "value", "limit", "op" (">=" | "<="), "passed", "role" ("change" | "keep"), "op_index"}.
    # None for critics that only answer in text (VLMs): their reasoning is the free text.
    checks: list[list[dict[str, Any]]] | None = None

    def to_json(self) -> dict[str, Any]:
        out = {"accepted": self.accepted, "best": self.best, "reasoning": self.reasoning, "source": self.source}
        if self.checks is not None:
            out["checks"] = self.checks
        return out

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "Decision":
        return cls(bool(d["accepted"]), d.get("best"), d.get("reasoning", ""), d.get("source", "critic"),
                   d.get("checks"))


class Critic(ABC):
    name: str = "critic"

    @abstractmethod
    def judge(self, original: np.ndarray, candidates: Sequence[np.ndarray], instruction: str,
              context: dict[str, Any] | None = None) -> Decision:
        """Judge candidates (each H, W, 3 uint8) against ``original`` for the short ``instruction``.

        ``context`` may carry the factor (``Factor.identity``, which ``Factor.from_json`` reads), camera and the observation's keypoint.
        A backend that gets a malformed answer returns ``Decision(False, None, why, "critic-failure")``.
        """

    def config(self) -> dict[str, Any]:
        return {"name": self.name}


CRITICS: Registry[Critic] = Registry("critic")
