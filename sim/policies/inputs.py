"""Observations (roboart.core Observation) -> the model's input batch of tensors."""
from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from roboart.core.observations import Observation

from .config import PolicyNetConfig, PolicyError


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div_(255.0)


class CheckpointPreprocess:
    """torch-hook's ``preprocess`` for a sample policy: observations -> ``(batch,)`` for
    ``PolicyNet.embedding(batch)`` (or ``act``), cameras and image size from the checkpoint's config.json::

        factory = "roboart.sim.policies:PolicyNet.from_pretrained"
        factory_args = ["sample_data/policies/hybrid"]
        method = "embedding"
        preprocess = "roboart.sim.policies.inputs:CheckpointPreprocess"
        preprocess_kwargs = { checkpoint = "sample_data/policies/hybrid" }
        layer = "pool"
        reduce = "none"
    """

    def __init__(self, checkpoint: str) -> None:
        from .checkpoint import CONFIG, read_meta

        meta = read_meta(checkpoint)
        self.cfg = PolicyNetConfig.from_json(meta["config"], where=f"{checkpoint}/{CONFIG}: field 'config'")

    def __call__(self, observations: Sequence[Observation]) -> tuple[dict[str, torch.Tensor]]:
        return (batch_from_observations(observations, self.cfg),)


def batch_from_observations(observations: Sequence[Observation], cfg: PolicyNetConfig,
                            device: str | torch.device = "cpu") -> dict[str, torch.Tensor]:
    """Stack observations into a model batch; errors name the observation and what is missing."""
    imgs: dict[str, list[np.ndarray]] = {c: [] for c in cfg.cameras}
    proprio, keypoints = [], []
    size = (cfg.image_size, cfg.image_size)
    for obs in observations:
        for c in cfg.cameras:
            if c not in obs.images:
                raise PolicyError(f"observation {obs.id}: camera {c!r} is missing (the policy uses {list(cfg.cameras)})")
            img = obs.images[c]
            if img.shape[:2] != size:
                raise PolicyError(f"observation {obs.id}: camera {c!r} image is {img.shape[:2]}, the policy "
                                  f"was trained on {size}")
            imgs[c].append(img)
        if obs.proprio is None or len(obs.proprio) != cfg.proprio_dim:
            raise PolicyError(f"observation {obs.id}: needs proprio of length {cfg.proprio_dim}")
        proprio.append(np.asarray(obs.proprio, dtype=np.float32))
        ins = obs.instruction
        if ins is None or ins.keypoint is None:
            raise PolicyError(f"observation {obs.id}: needs an instruction keypoint in {cfg.instruction_camera!r}")
        keypoints.append(np.asarray(ins.keypoint, dtype=np.float32))
    if not proprio:
        raise PolicyError("no observations to encode")
    batch = {c: images_to_tensor(np.stack(v)) for c, v in imgs.items()}
    batch["proprio"] = torch.from_numpy(np.stack(proprio))
    batch["keypoint"] = torch.from_numpy(np.stack(keypoints))
    return {k: v.to(device) for k, v in batch.items()}
