"""The editor contract.

An editor turns one camera image into ``n`` candidate edits for one factor. It sees only the
nominal image, the factor (its edit program, the camera's prompt) and generic assets, never the
simulator: otherwise a prediction would only repeat the ground truth.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..factors import Factor
from ..registry import Registry


@dataclass
class Candidate:
    """One edited image and how it was made (the parameters are stored in the run store)."""

    image: np.ndarray  # (H, W, 3) uint8, same size as the input
    params: dict[str, Any] = field(default_factory=dict)


class Editor(ABC):
    """Base class for editors. ``name`` is the registry key; ``config()`` enters the cache key."""

    name: str = "editor"

    @abstractmethod
    def edit(self, image: np.ndarray, factor: Factor, camera: str, n: int, seed: int,
             instruction: Any | None = None) -> list[Candidate]:
        """Return ``n`` candidates for ``image`` (H, W, 3 uint8) edited with ``factor.prompt(camera)``.

        ``instruction`` is the observation's Instruction (e.g. the target keypoint) so that
        editors can avoid covering what the policy must see. Deterministic for a given seed.
        """

    def config(self) -> dict[str, Any]:
        """Everything that changes the output besides the inputs (part of the cache key)."""
        return {"name": self.name}


EDITORS: Registry[Editor] = Registry("editor")
