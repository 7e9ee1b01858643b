"""``roboart train``: train a sample policy (hybrid or diffusion) on sim-cell demonstrations.

Appendix C's recipe scaled to a 2-core CPU: AdamW (weight decay 1e-4), linear warm-up then a
constant learning rate (``schedule="constant"``) or a cosine decay to ``min_lr`` at ``steps``
(``schedule="cosine"``, used to fine-tune the shipped sample policies: a constant rate leaves the
loss noisy at the end of a 100x shorter schedule than the paper's), EDM losses summed over the heads (hybrid: trajectory + waypoint + mode,
trained jointly). Deterministic and resumable: the batch of step s is drawn from
``default_rng([seed, s])`` and torch is seeded with (seed, s), so a resumed run repeats exactly
what an uninterrupted run would do. Checkpoints (``DIR/config.json`` + ``model.safetensors`` +
``train_state.pt``) are written every ``checkpoint_every`` steps, snapshots of the weights every
``snapshot_every`` steps under ``DIR/snapshots/step_XXXXXXX/``, and the loss log to
``DIR/loss_log.jsonl``.

``--data2 DIR --mix F`` draws a fraction F of every batch from a second dataset (co-fine-tuning on
targeted data, paper section 5.2); ``--init CKPT`` starts from a trained checkpoint (its
architecture and normalisation) instead of from scratch.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from roboart.core.errors import RoboartError


@dataclass
class TrainConfig:
    arch: str = "hybrid"
    data: str = ""
    out: str = ""
    data2: str | None = None
    mix: float = 0.0  # fraction of each batch from data2
    init: str | None = None  # start from this checkpoint
    steps: int = 3000  # paper 500K at batch 256 on accelerators; CPU budget ~30 min on shared cores
    batch_size: int = 32  # paper 256
    lr: float = 5e-4  # paper 1e-4 over 500K steps; higher for a 100x shorter schedule
    weight_decay: float = 1e-4  # paper table 3
    warmup: int = 200  # linear warm-up steps (paper 10K of 500K)
    schedule: str = "constant"  # or "cosine": decay from lr to min_lr over the steps after warm-up
    min_lr: float = 1e-5  # the cosine schedule's final rate
    seed: int = 0
    resume: bool = False
    checkpoint_every: int = 250
    snapshot_every: int = 1000
    log_every: int = 25
    threads: int = 1  # torch intra-op threads (the machine is shared)
    max_episodes: int | None = None
    d_model: int = 64
    fourier_freqs: int = 6  # PolicyNetConfig.fourier_freqs for a new model (0 = the first sample-policy phase)
    quiet: bool = False

    def __post_init__(self) -> None:
        from roboart.sim.policies.config import ARCHS, PolicyError

        if self.arch not in ARCHS:
            raise PolicyError(f"train: field 'arch' must be one of {', '.join(ARCHS)}, got {self.arch!r}")
        if not self.data:
            raise PolicyError("train: field 'data' is required (a `roboart sim collect` directory)")
        if not self.out:
            raise PolicyError("train: field 'out' is required (the checkpoint directory)")
        if not 0.0 <= self.mix < 1.0:
            raise PolicyError(f"train: field 'mix' must be in [0, 1), got {self.mix}")
        if self.mix > 0 and not self.data2:
            raise PolicyError("train: field 'mix' > 0 needs 'data2' (the second dataset)")
        for name in ("steps", "batch_size", "checkpoint_every", "snapshot_every", "log_every", "threads"):
            if int(getattr(self, name)) < 1:
                raise PolicyError(f"train: field {name!r} must be >= 1, got {getattr(self, name)}")
        if self.schedule not in ("constant", "cosine"):
            raise PolicyError(f"train: field 'schedule' must be 'constant' or 'cosine', got {self.schedule!r}")
        if not 0 <= self.min_lr <= self.lr:
            raise PolicyError(f"train: field 'min_lr' must be in [0, lr], got {self.min_lr}")
        if self.lr <= 0 or self.weight_decay < 0 or self.warmup < 0:
            raise PolicyError("train: fields 'lr' (> 0), 'weight_decay' and 'warmup' (>= 0) are out of range")


def _lr_at(cfg: TrainConfig, step: int) -> float:
    if step < cfg.warmup or cfg.schedule == "constant":
        return cfg.lr * min(1.0, (step + 1) / max(cfg.warmup, 1))
    t = (step - cfg.warmup) / max(cfg.steps - cfg.warmup, 1)  # 0 -> 1 after warm-up
    return cfg.min_lr + 0.5 * (cfg.lr - cfg.min_lr) * (1.0 + math.cos(math.pi * min(t, 1.0)))


def train(cfg: TrainConfig) -> Path:
    """Train (or resume) into ``cfg.out``; returns the checkpoint directory."""
    import numpy as np
    import torch

    from roboart.core.progress import progress
    from roboart.sim.policies.checkpoint import TRAIN_STATE, load_model, save_checkpoint
    from roboart.sim.policies.config import PolicyNetConfig, PolicyError
    from roboart.sim.policies.data import DemoData, concat_batches
    from roboart.sim.policies.model import PolicyNet

    torch.set_num_threads(cfg.threads)
    out = Path(cfg.out)
    state_path = out / TRAIN_STATE
    resuming = cfg.resume and state_path.is_file()
    if not cfg.resume and (out / "config.json").exists():
        raise PolicyError(f"{out}: already holds a checkpoint; pass --resume to continue it or choose another --out")

    if resuming:
        model, meta = load_model(out)
        if meta["config"]["arch"] != cfg.arch:
            raise PolicyError(f"{out}: checkpoint is {meta['config']['arch']!r}, --arch says {cfg.arch!r}")
        pcfg = model.cfg
    elif cfg.init:
        model, _ = load_model(cfg.init)
        if model.cfg.arch != cfg.arch:
            raise PolicyError(f"{cfg.init}: checkpoint is {model.cfg.arch!r}, --arch says {cfg.arch!r}")
        pcfg = model.cfg
    else:
        pcfg = PolicyNetConfig(arch=cfg.arch, d_model=cfg.d_model, fourier_freqs=cfg.fourier_freqs)
        model = None

    data = DemoData(cfg.data, pcfg.horizon, pcfg.cameras, cfg.max_episodes, quiet=cfg.quiet)
    data2 = DemoData(cfg.data2, pcfg.horizon, pcfg.cameras, quiet=cfg.quiet) if cfg.data2 else None
    size = data.images[pcfg.cameras[0]].shape[1]
    if size != pcfg.image_size:
        raise PolicyError(f"{cfg.data}: images are {size}x{size}, the policy config says {pcfg.image_size}")
    if model is None:
        torch.manual_seed(cfg.seed)
        model = PolicyNet(pcfg, data.normalization())
    model.train()

    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    start = 0
    if resuming:
        st = torch.load(state_path, map_location="cpu", weights_only=True)
        opt.load_state_dict(st["optimizer"])
        start = int(st["step"])
    out.mkdir(parents=True, exist_ok=True)
    extra = {**asdict(cfg), "n_episodes": data.n_episodes, "n_samples": len(data),
             "n_failed_skipped": data.n_failed, "train_seeds": [min(data.seeds), max(data.seeds)]}
    if data2 is not None:
        extra.update(n_episodes2=data2.n_episodes, n_samples2=len(data2))

    def checkpoint(step: int) -> None:
        save_checkpoint(model, out, step, extra)
        tmp = out / (TRAIN_STATE + ".tmp")
        torch.save({"optimizer": opt.state_dict(), "step": step}, tmp)
        os.replace(tmp, state_path)

    n2 = int(round(cfg.mix * cfg.batch_size)) if data2 is not None else 0
    n1 = cfg.batch_size - n2
    log_path = out / "loss_log.jsonl"
    if resuming and log_path.is_file():  # drop rows logged after the checkpoint we resume from
        rows = [r for r in log_path.read_text().splitlines() if r.strip() and json.loads(r)["step"] <= start]
        log_path.write_text("".join(r + "\n" for r in rows))
    log = log_path.open("a")
    acc: dict[str, float] = {}
    count = 0
    t0 = time.time()
    bar = progress(range(start, cfg.steps), desc=f"train {cfg.arch}", total=cfg.steps - start, quiet=cfg.quiet)
    step = start
    for step in bar:
        rng = np.random.default_rng([cfg.seed, step])
        torch.manual_seed(cfg.seed * 1_000_003 + step)
        batch = data.batch(rng.integers(0, len(data), n1))
        if n2:
            batch = concat_batches(batch, data2.batch(rng.integers(0, len(data2), n2)))
        for g in opt.param_groups:
            g["lr"] = _lr_at(cfg, step)
        losses = model.loss(batch)
        opt.zero_grad(set_to_none=True)
        losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        for k, v in losses.items():
            acc[k] = acc.get(k, 0.0) + float(v.detach())
        count += 1
        done = step + 1
        if done % cfg.log_every == 0 or done == cfg.steps:
            row = {"step": done, **{k: v / count for k, v in acc.items()}, "lr": _lr_at(cfg, step),
                   "elapsed_s": round(time.time() - t0, 1)}
            log.write(json.dumps(row) + "\n")
            log.flush()
            acc, count = {}, 0
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{row['loss']:.3f}")
        if done % cfg.checkpoint_every == 0 or done == cfg.steps:
            model.eval()
            checkpoint(done)
            model.train()
        if done % cfg.snapshot_every == 0:
            snap = out / "snapshots" / f"step_{done:07d}"
            snap.mkdir(parents=True, exist_ok=True)
            for name in ("config.json", "model.safetensors"):
                shutil.copy2(out / name, snap / name)
    log.close()
    return out


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, execute_steps: int | None = None) -> Path:
    """Copy only the files a user of the policy needs (config.json, model.safetensors), optionally
    setting how many actions of each chunk the controller executes before re-querying."""
    import json

    from roboart.sim.policies.checkpoint import read_meta
    from roboart.sim.policies.config import PolicyNetConfig

    meta = read_meta(src)
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    shutil.copy2(Path(src) / "model.safetensors", dst / "model.safetensors")
    if execute_steps is not None:
        meta["config"]["execute_steps"] = int(execute_steps)
        PolicyNetConfig.from_json(meta["config"])  # validate
    (dst / "config.json").write_text(json.dumps(meta, indent=2))
    return dst


__all__ = ["TrainConfig", "train", "export_checkpoint", "RoboartError"]


def add_fourier_features(src: str | os.PathLike, dst: str | os.PathLike, freqs: int = 6) -> Path:
    """Copy a checkpoint trained without Fourier keypoint/proprio features (``fourier_freqs = 0``)
    into one with them; the new projections start at zero, so the policy is unchanged until it is
    fine-tuned (``roboart train --init DST``). This is how the shipped sample policies were made
    (sample_data/README.md)."""
    import json

    import torch
    from safetensors.torch import load_file

    from roboart.sim.policies.checkpoint import save_checkpoint
    from roboart.sim.policies.config import Normalization, PolicyNetConfig
    from roboart.sim.policies.model import PolicyNet

    src = Path(src)
    meta = json.loads((src / "config.json").read_text())
    cfg = dict(meta["config"], fourier_freqs=freqs)
    torch.manual_seed(0)
    model = PolicyNet(PolicyNetConfig.from_json(cfg), Normalization.from_json(meta["normalization"]))
    model.load_state_dict(load_file(str(src / "model.safetensors")), strict=False)
    return save_checkpoint(model, dst, meta["step"], {"converted_from": str(src), "from_step": meta["step"]})
