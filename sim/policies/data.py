"""Demonstrations from ``roboart sim collect`` held in RAM for training.

Reads ``DIR/episodes/ep_<seed>.npz`` (keys: overhead (T, H, W, 3) uint8, wrist, proprio (T, 5),
action (T, 5), waypoint (T, 4), mode (T,), keypoint (2,), success, seed, factor); only successful
demonstrations are kept. Steps without a waypoint label (NaN, e.g. chunk-driven episodes) are
masked out of the waypoint loss. Every timestep t of an episode of length T is one training sample: the
observation at t, the action chunk action[t : t + horizon] (past the end: zero motion and the last
gripper command, i.e. "hold still") and the waypoint / mode labels at t. Images stay uint8.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from .config import Normalization, PolicyError
from .inputs import images_to_tensor

KEYS = ("overhead", "wrist", "proprio", "action", "waypoint", "mode", "keypoint", "success")


def episode_files(root: str | os.PathLike) -> list[Path]:
    ep_dir = Path(root) / "episodes"
    if not ep_dir.is_dir():
        raise PolicyError(f"{ep_dir}: no episodes folder (make one with `roboart sim collect --out {root}`)")
    files = sorted(ep_dir.glob("ep_*.npz"))
    if not files:
        raise PolicyError(f"{ep_dir}: no ep_*.npz demonstrations")
    return files


class DemoData:
    """All successful demonstrations of one collect directory, as flat per-timestep arrays."""

    def __init__(self, root: str | os.PathLike, horizon: int = 10, cameras=("overhead", "wrist"),
                 max_episodes: int | None = None, quiet: bool = True) -> None:
        from roboart.core.progress import progress

        self.root, self.horizon, self.cameras = Path(root), int(horizon), tuple(cameras)
        files = episode_files(root)
        imgs: dict[str, list[np.ndarray]] = {c: [] for c in self.cameras}
        cols: dict[str, list[np.ndarray]] = {k: [] for k in ("proprio", "waypoint", "mode", "keypoint", "chunk")}
        self.seeds: list[int] = []
        self.n_failed = 0
        for f in progress(files, desc=f"loading {self.root.name}", quiet=quiet):
            if max_episodes is not None and len(self.seeds) >= max_episodes:
                break
            try:
                with np.load(f, allow_pickle=False) as z:
                    missing = [k for k in KEYS if k not in z.files]
                    if missing:
                        raise PolicyError(f"{f}: missing key(s) {missing}")
                    if not bool(z["success"]):
                        self.n_failed += 1
                        continue
                    ep = {k: z[k] for k in KEYS}
                    seed = int(z["seed"]) if "seed" in z.files else len(self.seeds)
            except (OSError, ValueError) as exc:
                raise PolicyError(f"{f}: unreadable demonstration ({exc})") from None
            t = len(ep["action"])
            for c in self.cameras:
                imgs[c].append(ep[c])
            cols["proprio"].append(ep["proprio"].astype(np.float32))
            # waypoint label: target pose (4) + the gripper command of that step (applied on arrival)
            cols["waypoint"].append(np.concatenate([ep["waypoint"], ep["action"][:, 4:5]], axis=1).astype(np.float32))
            cols["mode"].append(ep["mode"].astype(np.float32))
            cols["keypoint"].append(np.repeat(ep["keypoint"].astype(np.float32)[None], t, axis=0))
            cols["chunk"].append(action_chunks(ep["action"].astype(np.float32), self.horizon))
            self.seeds.append(seed)
        if not self.seeds:
            raise PolicyError(f"{self.root}: no successful demonstrations among {len(files)} episodes")
        self.images = {c: np.concatenate(v) for c, v in imgs.items()}  # (N, H, W, 3) uint8
        self.proprio = np.concatenate(cols["proprio"])  # (N, 5)
        wp = np.concatenate(cols["waypoint"])  # (N, 5); NaN where a step had no waypoint (chunk actions)
        self.waypoint_valid = np.isfinite(wp).all(axis=1).astype(np.float32)  # (N,)
        self.waypoint = np.where(np.isfinite(wp), wp, 0.0).astype(np.float32)
        self.mode = np.concatenate(cols["mode"])  # (N,)
        self.keypoint = np.concatenate(cols["keypoint"])  # (N, 2)
        self.chunk = np.concatenate(cols["chunk"])  # (N, horizon, 5)

    def __len__(self) -> int:
        return len(self.proprio)

    @property
    def n_episodes(self) -> int:
        return len(self.seeds)

    def normalization(self) -> Normalization:
        def ms(x: np.ndarray) -> tuple[list[float], list[float]]:
            x = x.reshape(-1, x.shape[-1]).astype(np.float64)
            return x.mean(0).tolist(), np.maximum(x.std(0), 1e-3).tolist()

        am, asd = ms(self.chunk)
        pm, psd = ms(self.proprio)
        valid = self.waypoint_valid > 0
        wm, wsd = ms(self.waypoint[valid]) if valid.any() else ([0.0] * 5, [1.0] * 5)
        return Normalization(am, asd, pm, psd, wm, wsd)

    def batch(self, idx: np.ndarray) -> dict[str, torch.Tensor]:
        b = {c: images_to_tensor(self.images[c][idx]) for c in self.cameras}
        for name in ("proprio", "waypoint", "waypoint_valid", "mode", "keypoint"):
            b[name] = torch.from_numpy(getattr(self, name)[idx])
        b["action"] = torch.from_numpy(self.chunk[idx])
        return b


def action_chunks(action: np.ndarray, horizon: int) -> np.ndarray:
    """(T, 5) actions -> (T, horizon, 5) chunks; steps past the end hold still with the last grip."""
    t = len(action)
    idx = np.arange(t)[:, None] + np.arange(horizon)[None, :]  # (T, H)
    chunk = action[np.minimum(idx, t - 1)].copy()
    past = idx >= t
    chunk[..., :4][past] = 0.0
    return chunk


def concat_batches(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: torch.cat([a[k], b[k]]) for k in a}
