"""Tiny synthetic demonstrations and observations for the policy tests (shapes of `roboart sim collect`)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from roboart.core.observations import Instruction, Observation


def write_episodes(root: Path, n: int = 6, t: int = 12, size: int = 96, fail_every: int = 0) -> Path:
    """DIR/episodes/ep_<seed>.npz with a learnable rule: the action points at the keypoint."""
    ep_dir = root / "episodes"
    ep_dir.mkdir(parents=True, exist_ok=True)
    for seed in range(n):
        rng = np.random.default_rng(seed)
        kp = rng.uniform(20, size - 20, 2).astype(np.float32)
        over = rng.integers(0, 255, (t, size, size, 3), dtype=np.uint8)
        y, x = int(kp[1]), int(kp[0])
        over[:, y - 3:y + 3, x - 3:x + 3] = (255, 0, 0)
        wrist = rng.integers(0, 255, (t, size, size, 3), dtype=np.uint8)
        proprio = np.zeros((t, 5), np.float32)
        proprio[:, 0] = np.linspace(0.4, 0.6, t)
        proprio[:, 4] = 1.0
        direction = (kp / size - 0.5) * 0.08
        action = np.zeros((t, 5), np.float32)
        action[:, :2] = direction
        action[:, 2] = -0.02
        action[:, 4] = np.where(np.arange(t) > t // 2, 0.0, 1.0)
        waypoint = np.tile(np.r_[kp / size, 0.05, 0.0].astype(np.float32), (t, 1))
        mode = (np.arange(t) >= t // 2).astype(np.int64)
        np.savez(ep_dir / f"ep_{seed:06d}.npz", overhead=over, wrist=wrist, proprio=proprio, action=action,
                 waypoint=waypoint, mode=mode, keypoint=kp, success=np.bool_(not (fail_every and seed % fail_every == 0)),
                 seed=np.int64(seed), factor=np.str_("nominal"))
    return root


def observations(n: int = 3, size: int = 96, seed: int = 0) -> list[Observation]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        imgs = {c: rng.integers(0, 255, (size, size, 3), dtype=np.uint8) for c in ("overhead", "wrist")}
        out.append(Observation(f"ep{i}", 0, imgs, np.array([0.45, 0.0, 0.3, 0.0, 1.0], np.float32),
                               Instruction(camera="overhead", keypoint=tuple(rng.uniform(0, size, 2)))))
    return out
