"""A tiny torch policy that mimics LeRobot's policy API and checkpoint layout (lerobot 0.4), for
testing the "your own LeRobot policy" recipe where the lerobot package cannot be installed.

What it mimics (and nothing more):

- ``MimicACTPolicy.from_pretrained(path)`` / ``save_pretrained(path)``: a ``pretrained_model`` folder
  with ``config.json`` (``type``, ``input_features`` / ``output_features`` as {type, shape}) and
  ``model.safetensors``;
- ``predict_action_chunk(batch)`` -> (B, chunk_size, action_dim), ``select_action(batch)`` running
  the network only when its action queue is empty, ``reset()``; the batch as LeRobot's
  preprocessor hands it over: ``observation.images.<camera>`` (B, 3, H, W) in [0, 1] and
  ``observation.state`` (B, D) and, if its config names it, ``observation.environment_state``, already normalised (0.4 normalises outside the model);
- ACT's module names and layouts: ``model.backbone`` (a conv net per image), ``model.encoder``
  (a sequence-first transformer encoder: (S, B, C)), ``model.action_head``;
- ``write_preprocessor(path, ...)``: ``policy_preprocessor.json`` with LeRobot's steps
  (rename, to_batch, device, normalizer) and the normaliser's statistics as flat
  ``<feature>.<stat>`` tensors in ``policy_preprocessor_step_3_normalizer_processor.safetensors``.
"""
from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch
from torch import nn

STATE_FILE = "policy_preprocessor_step_3_normalizer_processor.safetensors"


class _Backbone(nn.Module):
    def __init__(self, d: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(nn.Conv2d(3, 8, 5, stride=4, padding=2), nn.ReLU(), nn.Conv2d(8, d, 3, stride=2, padding=1),
                                  nn.AdaptiveAvgPool2d(2))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:  # like torchvision's IntermediateLayerGetter
        return {"feature_map": self.conv(x)}  # (B, d, 2, 2)


class _MimicACT(nn.Module):
    def __init__(self, cfg: Mapping[str, Any]) -> None:
        super().__init__()
        d = int(cfg["dim_model"])
        self.image_keys = [k for k, v in cfg["input_features"].items() if v["type"] == "VISUAL"]
        state = cfg["input_features"].get("observation.state")
        env = cfg["input_features"].get("observation.environment_state")  # ACT's second state token
        self.backbone = _Backbone(d)
        self.state_proj = nn.Linear(int(state["shape"][0]), d) if state else None
        self.env_state_proj = nn.Linear(int(env["shape"][0]), d) if env else None
        n_tokens = 4 * len(self.image_keys) + (1 if state else 0) + (1 if env else 0)
        self.pos = nn.Parameter(torch.randn(n_tokens, 1, d) * 0.1)
        layer = nn.TransformerEncoderLayer(d, 2, 2 * d, dropout=0.0)  # sequence-first, as ACT's encoder
        self.encoder = nn.TransformerEncoder(layer, 1, enable_nested_tensor=False)
        self.queries = nn.Parameter(torch.randn(int(cfg["chunk_size"]), d) * 0.1)
        self.action_head = nn.Linear(d, int(cfg["output_features"]["action"]["shape"][0]))

    def forward(self, batch: dict[str, Any]) -> tuple[torch.Tensor, None]:
        tokens = []
        for img in batch["observation.images"]:
            fmap = self.backbone(img)["feature_map"]  # (B, d, 2, 2)
            tokens.append(fmap.flatten(2).permute(2, 0, 1))  # (4, B, d)
        if self.state_proj is not None:
            tokens.append(self.state_proj(batch["observation.state"])[None])  # (1, B, d)
        if self.env_state_proj is not None:
            tokens.append(self.env_state_proj(batch["observation.environment_state"])[None])  # (1, B, d)
        enc = self.encoder(torch.cat(tokens) + self.pos)  # (S, B, d)
        latent = enc.mean(0)[:, None, :] + self.queries[None]  # (B, chunk, d): what the head sees
        return self.action_head(latent), None


class MimicACTPolicy(nn.Module):
    name = "mimic_act"

    def __init__(self, config: Mapping[str, Any]) -> None:
        super().__init__()
        self.config = dict(config)
        self.model = _MimicACT(config)
        self.reset()

    @classmethod
    def make(cls, input_features: Mapping[str, Any], action_dim: int = 5, dim_model: int = 16, chunk_size: int = 4,
             seed: int = 0) -> "MimicACTPolicy":
        torch.manual_seed(seed)
        return cls({"type": cls.name, "input_features": dict(input_features),
                    "output_features": {"action": {"type": "ACTION", "shape": [action_dim]}},
                    "dim_model": dim_model, "chunk_size": chunk_size, "n_action_steps": chunk_size})

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str, **kwargs: Any) -> "MimicACTPolicy":
        from safetensors.torch import load_file

        root = Path(pretrained_name_or_path)
        if not (root / "config.json").is_file():
            raise FileNotFoundError(f"config.json not found in {root}")
        policy = cls(json.loads((root / "config.json").read_text()))
        policy.load_state_dict(load_file(str(root / "model.safetensors")))
        return policy.eval()

    def save_pretrained(self, path: str | Path) -> Path:
        from safetensors.torch import save_file

        root = Path(path)
        root.mkdir(parents=True, exist_ok=True)
        (root / "config.json").write_text(json.dumps(self.config, indent=2))
        save_file({k: v.contiguous() for k, v in self.state_dict().items()}, str(root / "model.safetensors"))
        return root

    def reset(self) -> None:
        self._action_queue: deque = deque([], maxlen=int(self.config["n_action_steps"]))

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Any]) -> torch.Tensor:
        batch = dict(batch)
        batch["observation.images"] = [batch[k] for k in self.model.image_keys]
        return self.model(batch)[0]

    @torch.no_grad()
    def select_action(self, batch: dict[str, Any]) -> torch.Tensor:
        if len(self._action_queue) == 0:
            self._action_queue.extend(self.predict_action_chunk(batch).transpose(0, 1))
        return self._action_queue.popleft()


def write_preprocessor(path: str | Path, features: Mapping[str, Any], norm_map: Mapping[str, str],
                       stats: Mapping[str, Mapping[str, Any]], rename_map: Mapping[str, str] | None = None,
                       extra_steps: list[dict] | None = None) -> Path:
    """policy_preprocessor.json + its normaliser statistics, laid out as lerobot 0.4 saves them."""
    from safetensors.torch import save_file

    root = Path(path)
    steps = [{"registry_name": "rename_observations_processor", "config": {"rename_map": dict(rename_map or {})}},
             {"registry_name": "to_batch_processor", "config": {}},
             {"registry_name": "device_processor", "config": {"device": "cpu", "float_dtype": None}},
             {"registry_name": "normalizer_processor",
              "config": {"eps": 1e-8, "features": dict(features), "norm_map": dict(norm_map)},
              "state_file": STATE_FILE}] + list(extra_steps or [])
    (root / "policy_preprocessor.json").write_text(json.dumps({"name": "policy_preprocessor", "steps": steps}, indent=2))
    flat = {f"{key}.{name}": torch.as_tensor(np.asarray(value, dtype=np.float32))
            for key, sub in stats.items() for name, value in sub.items()}
    save_file(flat, str(root / STATE_FILE))
    return root
