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

from roboart.core.devices import check_device
from roboart.core.embedders.base import PolicyEmbedder
from roboart.core.observations import Observation

from .checkpoint import CONFIG, WEIGHTS, load_model, read_meta
from .config import PolicyError, PolicyNetConfig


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
        self.weights_sha256 = _weights_sha256(path)

    def embed(self, observations: Sequence[Observation]) -> np.ndarray:
        import torch

        from .inputs import batch_from_observations

        obs = list(observations)
        if not obs:
            return np.zeros((0, self.dim), dtype=np.float32)
        out = []
        with torch.no_grad():
            for start in range(0, len(obs), self.batch_size):
                batch = batch_from_observations(obs[start:start + self.batch_size], self.model.cfg, self.device)
                out.append(self.model.embedding(batch)[:, self.columns].cpu().numpy().astype(np.float32))
        return np.concatenate(out)

    def config(self) -> dict[str, Any]:
        return _config(self.name, self.dim, self.path, self.arch, self.meta.get("step"), self.weights_sha256,
                       self.tokens)

    @classmethod
    def static_config(cls, path: str | os.PathLike, device: str = "cpu", batch_size: int = 64,
                      tokens: str = "all") -> dict[str, Any] | None:
        """``config()`` from config.json and the weights' hash alone, without torch or a model
        (a cached run looks its embeddings up with it); None where building would refuse the
        parameters (the constructor then says why)."""
        try:
            meta = read_meta(path)
            cfg = PolicyNetConfig.from_json(meta["config"], where=f"{Path(path) / CONFIG}: field 'config'")
        except PolicyError:
            return None
        groups = cfg.token_groups()
        if tokens != "all" and tokens not in groups:
            return None
        dim = len(range(cfg.embedding_dim)[groups.get(tokens, slice(None))])
        return _config(cls.name, dim, str(path), cfg.arch, meta.get("step"), _weights_sha256(path), tokens)


def _weights_sha256(path: str | os.PathLike) -> str | None:
    weights = Path(path) / WEIGHTS
    return hashlib.sha256(weights.read_bytes()).hexdigest() if weights.is_file() else None


def _config(name: str, dim: int, path: str, arch: str, step: Any, sha: str | None, tokens: str) -> dict[str, Any]:
    out = {"name": name, "dim": dim, "path": path, "arch": arch, "step": step, "weights_sha256": sha}
    if tokens != "all":  # only then: the existing run stores' cache keys stay valid
        out["tokens"] = tokens
    return out
