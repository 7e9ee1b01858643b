"""The red-teaming embedding of a sample policy (core PolicyEmbedder contract).

It is the representation the policy's diffusion head is conditioned on, computed by the model's
own forward path (``PolicyNet.embedding``):

- hybrid: mean and max over the fused observation-instruction tokens, concatenated ->
  D = 2 * d_model (128 by default; the paper's pi_hyb embedding is in R^512);
- diffusion: all fused context tokens flattened -> D = n_tokens * d_model (18 * 64 = 1152 by
  default; the paper's pi_dfn embedding is 515 x 513).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from roboart.core.devices import check_device
from roboart.core.embedders.base import PolicyEmbedder
from roboart.core.observations import Observation

from .checkpoint import load_model
from .config import PolicyError
from .inputs import batch_from_observations


class PolicyCheckpointEmbedder(PolicyEmbedder):
    name = "policy"

    def __init__(self, path: str | os.PathLike, device: str = "cpu", batch_size: int = 64,
                 tokens: str = "all") -> None:
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise PolicyError(f"policy embedder: batch_size must be an integer >= 1, got {batch_size!r}")
        check_device(device, "policy embedder")
        self.path, self.device, self.batch_size = str(path), device, int(batch_size)
        self.model, self.meta = load_model(path, device)
        self.arch = self.model.cfg.arch
        # which context tokens of a diffusion policy's embedding to keep (sample_data/experiment/
        # PROTOCOL.md, round 2); "all" = the whole embedding, the only choice for a hybrid policy
        groups = self.model.cfg.token_groups()
        if tokens != "all" and tokens not in groups:
            choices = ", ".join(groups) if groups else "all (a hybrid policy pools every token)"
            raise PolicyError(f"policy embedder: tokens must be one of {choices}; got {tokens!r}")
        self.tokens = tokens
        self.columns = groups.get(tokens, slice(None))
        self.dim = len(range(self.model.cfg.embedding_dim)[self.columns])
        # The weights' content hash enters config() (and so the run store's cache key): a checkpoint
        # retrained in place must not reuse the old checkpoint's cached embeddings.
        weights = Path(path) / "model.safetensors"
        self.weights_sha256 = hashlib.sha256(weights.read_bytes()).hexdigest() if weights.is_file() else None

    @torch.no_grad()
    def embed(self, observations: Sequence[Observation]) -> np.ndarray:
        obs = list(observations)
        if not obs:
            return np.zeros((0, self.dim), dtype=np.float32)
        out = []
        for start in range(0, len(obs), self.batch_size):
            batch = batch_from_observations(obs[start:start + self.batch_size], self.model.cfg, self.device)
            out.append(self.model.embedding(batch)[:, self.columns].cpu().numpy().astype(np.float32))
        return np.concatenate(out)

    def config(self) -> dict[str, Any]:
        out = {"name": self.name, "dim": self.dim, "path": self.path, "arch": self.arch,
               "step": self.meta.get("step"), "weights_sha256": self.weights_sha256}
        if self.tokens != "all":  # only then: the existing run stores' cache keys stay valid
            out["tokens"] = self.tokens
        return out
