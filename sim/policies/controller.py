"""A trained policy as a sim-cell Controller: ``reset(seed)`` then ``act(obs) -> action dict``.

- ``{"type": "chunk", "actions": (execute_steps, 5) float32}``: the first ``execute_steps`` actions
  of the predicted 10-step chunk, executed open loop at 10 Hz before the cell queries again
  (appendix C executes the whole chunk: ``execute_steps = horizon = 10``, the default).
- ``{"type": "waypoint", "pose": (4,) [x, y, z, yaw], "gripper": g}`` (hybrid only, when the mode
  head says "waypoint phase", p_dense < 0.5): executed by the cell's IK planner; g (1 open, 0 closed)
  is the waypoint head's fifth output, thresholded at 0.5.

Hybrid dicts carry ``"mode"`` (0 waypoint / 1 dense), which the cell records. Only the head in use
is sampled (10 Heun steps = 19 denoiser calls per query).

Sampling is deterministic for a given ``reset(seed)``: the initial diffusion noise comes from a
generator seeded there.
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np
import torch

from .checkpoint import load_model
from .inputs import batch_from_observations


class PolicyController:
    def __init__(self, model, meta: dict[str, Any] | None = None, device: str = "cpu",
                 ode_steps: int | None = None) -> None:
        self.model, self.meta, self.device = model.eval(), meta or {}, device
        self.cfg = model.cfg
        self.ode_steps = ode_steps or self.cfg.ode_steps
        self.generator = torch.Generator(device=device)
        self.reset(0)

    @property
    def name(self) -> str:
        return self.cfg.arch

    def reset(self, seed: int = 0) -> None:
        self.generator.manual_seed(int(seed) & 0xFFFF_FFFF_FFFF)

    def act(self, obs) -> dict[str, Any]:
        batch = batch_from_observations([obs], self.cfg, self.device)
        with torch.no_grad():
            ctx, readout = self.model.fuse(batch)
            if self.cfg.hybrid and float(self.model.p_dense(readout)[0]) < 0.5:  # only the head in use is sampled
                wp = self.model.sample_waypoint(readout, self.generator, self.ode_steps)[0].cpu().numpy()
                return {"type": "waypoint", "pose": wp[:4].astype(np.float32),
                        "gripper": float(wp[4] >= 0.5), "mode": 0}
            chunk = self.model.sample_chunk(ctx, self.generator, self.ode_steps)[0].cpu().numpy()
        out = {"type": "chunk", "actions": chunk[:self.cfg.execute_steps].astype(np.float32)}
        if self.cfg.hybrid:
            out["mode"] = 1
        return out


def load_policy(path: str | os.PathLike, device: str = "cpu", ode_steps: int | None = None) -> PolicyController:
    """Load a checkpoint directory (``roboart train --out``) as a Controller."""
    model, meta = load_model(path, device)
    return PolicyController(model, meta, device, ode_steps)
