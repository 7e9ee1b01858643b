"""The policy-embedder contract: a batch of observations -> embeddings (B, D)."""
from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, Sequence

import numpy as np

from ..observations import Observation
from ..registry import Registry


class PolicyEmbedder(ABC):
    """Maps observations to the policy's own latent. Token sets are flattened (e.g. 515x513 -> D)."""

    name: str = "embedder"
    dim: int  # D, documented per backend
    batch_size: int = 64

    @abstractmethod
    def embed(self, observations: Sequence[Observation]) -> np.ndarray:
        """Return float32 embeddings of shape (len(observations), D). Deterministic."""

    def config(self) -> dict[str, Any]:
        return {"name": self.name, "dim": getattr(self, "dim", None)}

    @classmethod
    def static_config(cls, **params: Any) -> dict[str, Any] | None:
        """What ``cls(**params).config()`` would return, computed without building the backend
        (no model loaded, no heavy import), or None when it cannot be known that way. A cached run
        keys its embeddings with it and so never builds an embedder it does not call; a backend
        that offers it must return exactly its ``config()`` (the pipeline's tests compare them)."""
        return None


EMBEDDERS: Registry[PolicyEmbedder] = Registry("embedder")
