"""Policy checkpoints: a directory usable as ``--policy DIR``.

    DIR/
      config.json         {"format": "roboart.policy", "version": 1, "config": {...PolicyNetConfig},
                           "normalization": {...}, "step": N, "train": {...}}
      model.safetensors   the weights (safetensors: loading never runs code)
      train_state.pt      optional: optimizer, step and RNG states for ``roboart train --resume``
                          (a plain dict of tensors, loaded with ``torch.load(weights_only=True)``)
      loss_log.jsonl      optional: one line per logged step
      snapshots/step_XXXXXXX/{config.json, model.safetensors}   optional earlier checkpoints

A checkpoint of another format version fails with :class:`PolicyError` naming the file.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .config import FORMAT, FORMAT_VERSION, Normalization, PolicyNetConfig, PolicyError

CONFIG = "config.json"
WEIGHTS = "model.safetensors"
TRAIN_STATE = "train_state.pt"


def save_checkpoint(model, path: str | os.PathLike, step: int = 0, extra: dict[str, Any] | None = None) -> Path:
    """Write config.json + model.safetensors atomically (tmp files, then rename)."""
    from safetensors.torch import save_file

    root = Path(path)
    root.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    save_file(state, str(root / (WEIGHTS + ".tmp")))
    meta = {"format": FORMAT, "version": FORMAT_VERSION, "config": model.cfg.to_json(),
            "normalization": model.norm.to_json(), "step": int(step), "train": extra or {}}
    (root / (CONFIG + ".tmp")).write_text(json.dumps(meta, indent=2))
    os.replace(root / (WEIGHTS + ".tmp"), root / WEIGHTS)
    os.replace(root / (CONFIG + ".tmp"), root / CONFIG)
    return root


def read_meta(path: str | os.PathLike) -> dict[str, Any]:
    """Read and check ``DIR/config.json`` (format and version)."""
    root = Path(path)
    cpath = root / CONFIG
    if not root.is_dir():
        raise PolicyError(f"{root}: not a policy checkpoint directory")
    if not cpath.is_file():
        raise PolicyError(f"{cpath}: not a policy checkpoint (config.json is missing)")
    try:
        meta = json.loads(cpath.read_text())
    except json.JSONDecodeError as exc:
        raise PolicyError(f"{cpath}: invalid JSON ({exc})") from None
    if meta.get("format") != FORMAT:
        raise PolicyError(f"{cpath}: field 'format' must be {FORMAT!r}, got {meta.get('format')!r}")
    if meta.get("version") != FORMAT_VERSION:
        raise PolicyError(f"{cpath}: field 'version' is {meta.get('version')!r}; this roboart reads policy "
                          f"checkpoints of version {FORMAT_VERSION} (retrain with `roboart train`)")
    for key in ("config", "normalization"):
        if not isinstance(meta.get(key), dict):
            raise PolicyError(f"{cpath}: field {key!r} is missing")
    return meta


def load_model(path: str | os.PathLike, device: str = "cpu"):
    """-> (PolicyNet in eval mode, meta dict)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    from .model import PolicyNet

    root = Path(path)
    meta = read_meta(root)
    cfg = PolicyNetConfig.from_json(meta["config"], where=f"{root / CONFIG}: field 'config'")
    norm = Normalization.from_json(meta["normalization"], where=f"{root / CONFIG}: field 'normalization'")
    wpath = root / WEIGHTS
    if not wpath.is_file():
        raise PolicyError(f"{wpath}: weights file is missing")
    _check_shapes(cfg, norm, root)  # before allocating the model config.json describes
    model = PolicyNet(cfg, norm)
    try:
        state = load_file(str(wpath))
    except (SafetensorError, OSError) as exc:
        raise PolicyError(f"{wpath}: unreadable weights ({exc})") from None
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0] if str(exc) else "mismatch"
        raise PolicyError(f"{wpath}: weights do not match the architecture in config.json ({first})") from None
    return model.to(device).eval(), meta


def _check_shapes(cfg: PolicyNetConfig, norm: Normalization, root: Path) -> None:
    """Compare the tensors config.json implies (a model built on torch's "meta" device: no memory)
    with the shapes in the weights file's header, so a config that does not fit its weights is
    refused before anything is allocated."""
    import torch
    from safetensors import SafetensorError, safe_open

    from .model import PolicyNet

    with torch.device("meta"):
        wanted = {k: tuple(v.shape) for k, v in PolicyNet(cfg, norm).state_dict().items()}
    try:
        with safe_open(str(root / WEIGHTS), framework="pt") as fh:
            stored = {k: tuple(fh.get_slice(k).get_shape()) for k in fh.keys()}
    except (SafetensorError, OSError) as exc:
        raise PolicyError(f"{root / WEIGHTS}: unreadable weights ({exc})") from None
    for key in sorted(set(wanted) | set(stored)):
        if wanted.get(key) != stored.get(key):
            raise PolicyError(f"{root / CONFIG}: the architecture in it and {WEIGHTS} do not match (tensor {key!r}: "
                              f"config.json implies {wanted.get(key, 'no such tensor')}, the weights hold "
                              f"{stored.get(key, 'none')})")
