"""Observations -> a LeRobot policy's batch, normalised as LeRobot does, for ``torch-hook``.

A LeRobot policy (lerobot 0.4 and later) is fed a batch dict by the ``policy_preprocessor`` pipeline
saved beside its weights: ``observation.images.<camera>`` (B, 3, H, W) float32 in [0, 1],
``observation.state`` (B, D) float32 and ``task`` (B strings), normalised by the pipeline's
``normalizer_processor`` step with the statistics of the training dataset. ``LeRobotPreprocess``
builds that batch, and runs the checkpoint's own saved pipeline on it::

    params = { factory = "lerobot.policies.act.modeling_act:ACTPolicy.from_pretrained",
               factory_args = ["CKPT"], method = "predict_action_chunk", layer = "model.encoder", batch_dim = 1,
               preprocess = "roboart.core.embedders.lerobot_preprocess:LeRobotPreprocess",
               preprocess_kwargs = { checkpoint = "CKPT" } }

(``preprocess = "lerobot"`` is torch-hook's short name for it; its ``checkpoint`` then defaults to
``factory_args[0]``.)

- ``pipeline``: which code runs the checkpoint's ``policy_preprocessor.json``. ``"auto"`` (default):
  LeRobot's own ``PolicyProcessorPipeline.from_pretrained`` where ``import lerobot`` works (every step
  it saved: rename, batching, device, dtype, normaliser, a VLA's newline/tokenizer/packing steps),
  else roboart's built-in one below. ``"lerobot"`` requires lerobot; ``"builtin"`` never uses it.
  LeRobot's pipeline gets the unnormalised batch described here (what a robot hands it) and its
  ``device_processor`` runs on ``device`` (default ``"cpu"``; torch-hook moves the result to its own
  device). A tokenizer step loads its tokenizer as LeRobot does (a local folder, or a hub id in the
  Hugging Face cache: set ``HF_HUB_OFFLINE=1`` where there is no network).

- ``cameras``: roboart camera name -> LeRobot key; by default every camera ``<name>`` of an
  observation becomes the policy's image feature that the LeRobot dataset reader names ``<name>``
  (``observation.images.top`` -> ``top``, ``observation.image`` -> ``image``: the reader's
  default, inverted against the checkpoint's ``input_features``), else ``observation.images.<name>``.
  A table (``{ overhead = "observation.images.top" }``) uses only the cameras it names.
- ``observation.state``: the observation's proprio (float32); ``task``: its instruction text ("" if none).
- every other feature the LeRobot dataset reader keeps in an observation's ``metadata["features"]``
  (``observation.environment_state``, velocities, efforts, ...: feature key -> numbers) as (B, D)
  float32 under its key.
- ``checkpoint`` (optional): the ``pretrained_model`` folder, or a hub id already in the local
  Hugging Face cache (``revision`` picks a branch, tag or commit; nothing is downloaded). Its
  ``config.json`` ``input_features`` say which keys the policy reads: only those are built, and one
  no observation field gives, or an image or state of another shape, is an error naming the
  observation and the key. The built-in pipeline applies its ``policy_preprocessor.json`` steps in order:
  ``rename_observations_processor`` (``rename_map``) and ``normalizer_processor`` (``features``,
  ``norm_map``, ``eps``, ``normalize_observation_keys`` and the statistics in its ``state_file``: flat
  ``<feature>.<stat>`` tensors in safetensors); ``to_batch_processor`` and ``device_processor`` have
  nothing to do here (the batch is built batched; torch-hook moves it to its device). Any other step
  (a tokenizer, ...) is an error naming it: such a policy needs lerobot installed. Without
  ``policy_preprocessor.json`` (lerobot before 0.4 normalised inside the model) nothing is normalised.

Normalisation modes, as lerobot 0.4 defines them: ``MEAN_STD`` (x - mean) / (std + eps); ``MIN_MAX``
2 (x - min) / (max - min) - 1; ``QUANTILES`` / ``QUANTILE10`` the same with q01, q99 / q10, q90 (a zero
range becomes eps); ``IDENTITY``, or a feature without statistics, unchanged. ACTION features are
outputs and left alone. Visual statistics of shape (C,) broadcast as (C, 1, 1).

Calling it returns ``(batch,)``, so torch-hook calls ``method(batch)``. ``config()`` (which enters the
embedder's cache key) holds the checkpoint, its cached revision, the cameras and a hash of the
preprocessor steps and statistics (and, when LeRobot's pipeline runs, lerobot's version). The
built-in pipeline is tested against a LeRobot-API mimic (tests/core/lerobot_mimic.py) and, with
LeRobot's own, against lerobot 0.7 itself (pytest marker ``lerobot``; scripts/test_lerobot.sh runs
them in a Python 3.12 venv).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from ..editors.weights import resolve_weights
from ..observations import Observation
from ..registry import BackendError, require_package

CAMERA_PREFIX = "observation.images."
STATE_KEY = "observation.state"
TASK_KEY = "task"
FEATURES_META = "features"  # Observation.metadata key: the dataset's other observation.* features
PREPROCESSOR = "policy_preprocessor.json"
POLICY_CONFIG = "config.json"
NOTHING_TO_DO = ("to_batch_processor", "device_processor")  # batching and device placement happen elsewhere
APPLIED = ("rename_observations_processor", "normalizer_processor")
MODES = ("IDENTITY", "MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10")
RANGE_STATS = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}
WHO = "LeRobot preprocess"
PIPELINES = ("auto", "lerobot", "builtin")


def lerobot_importable() -> bool:
    import importlib.util

    return importlib.util.find_spec("lerobot") is not None


def default_camera_name(key: str) -> str:
    """The camera name the LeRobot dataset reader (core/datasets) gives feature ``key``."""
    from ..datasets.lerobot_options import default_camera_name as name

    return name(key)


def _json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BackendError(f"{WHO}: {path}: unreadable JSON ({' '.join(str(exc).split())})") from None


class _Normalizer:
    """One ``normalizer_processor`` step: per-feature type, mode and statistics (float32 tensors)."""

    def __init__(self, config: Mapping[str, Any], stats: dict[str, dict[str, Any]], where: str) -> None:
        self.eps = float(config.get("eps", 1e-8))
        features = config.get("features") or {}
        norm_map = config.get("norm_map") or {}
        if not isinstance(features, Mapping) or not isinstance(norm_map, Mapping):
            raise BackendError(f"{WHO}: {where}: fields 'features' and 'norm_map' must be tables")
        for kind, mode in norm_map.items():
            if mode not in MODES:
                raise BackendError(f"{WHO}: {where}: norm_map {kind!r} is {mode!r}; roboart applies {', '.join(MODES)}")
        self.types = {k: str((v or {}).get("type", "")) for k, v in features.items()}
        self.modes = {str(k): str(v) for k, v in norm_map.items()}
        keys = config.get("normalize_observation_keys")
        self.only = None if keys is None else set(keys)
        self.stats = stats
        self.where = where

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        out = dict(batch)
        for key, kind in self.types.items():
            if kind == "ACTION" or key not in out or (self.only is not None and key not in self.only):
                continue
            mode = self.modes.get(kind, "IDENTITY")
            stats = self.stats.get(key)
            if mode == "IDENTITY" or not stats:
                continue
            x = out[key]
            if mode == "MEAN_STD":
                mean, std = self._stat(key, stats, "mean", kind, x), self._stat(key, stats, "std", kind, x)
                out[key] = (x - mean) / (std + self.eps)
            else:
                lo_name, hi_name = RANGE_STATS[mode]
                lo, hi = self._stat(key, stats, lo_name, kind, x), self._stat(key, stats, hi_name, kind, x)
                span = hi - lo
                span = span.masked_fill(span == 0, self.eps)
                out[key] = 2.0 * (x - lo) / span - 1.0
        return out

    def _stat(self, key: str, stats: Mapping[str, Any], name: str, kind: str, x: Any) -> Any:
        if name not in stats:
            raise BackendError(f"{WHO}: {self.where}: feature {key!r} is normalised {self.modes[kind]} but its "
                               f"statistics have no {name!r} (they have {', '.join(sorted(stats)) or 'none'})")
        t = stats[name].to(device=x.device, dtype=x.dtype)
        if kind == "VISUAL" and t.ndim == 1:
            t = t.reshape(-1, 1, 1)  # (C,) -> (C, 1, 1): broadcast over (B, C, H, W)
        return t


class LeRobotPreprocess:
    """``list[Observation] -> (batch,)`` for a LeRobot policy; see the module docstring."""

    def __init__(self, checkpoint: str | Path | None = None, cameras: Mapping[str, str] | None = None,
                 revision: str | None = None, pipeline: str = "auto", device: str = "cpu") -> None:
        if pipeline not in PIPELINES:
            raise BackendError(f"{WHO}: field 'pipeline' must be one of {', '.join(PIPELINES)}, got {pipeline!r}")
        if pipeline == "lerobot" and not lerobot_importable():
            raise BackendError(f"{WHO}: pipeline = \"lerobot\" needs the lerobot package (lerobot 0.7: Python >= "
                               "3.12, pip install 'lerobot>=0.7,<0.8'); pipeline = \"builtin\" runs without it")
        self.pipeline, self.device = pipeline, str(device)
        self._lerobot: Any = None  # LeRobot's own PolicyProcessorPipeline, when it runs
        if cameras is not None and (not isinstance(cameras, Mapping)
                                    or not all(isinstance(k, str) and isinstance(v, str) and v
                                               for k, v in cameras.items())):
            raise BackendError(f"{WHO}: field 'cameras' must be a table of camera name -> LeRobot key "
                               f"(e.g. {{ overhead = \"observation.images.top\" }}), got {cameras!r}")
        self.cameras = None if cameras is None else dict(cameras)
        self.checkpoint: str | None = None
        self.revision: str | None = None
        self.input_features: dict[str, tuple[str, tuple[int, ...]]] | None = None
        self.steps: list[tuple[str, Any]] = []
        self._digest: str | None = None
        if checkpoint is not None:
            w = resolve_weights(checkpoint, WHO, "checkpoint=outputs/train/act/checkpoints/last/pretrained_model",
                                revision=revision, extra="vlm")
            self.checkpoint, self.revision = w.name, w.revision
            self._read_checkpoint(w.path)
        elif revision is not None:
            raise BackendError(f"{WHO}: field 'revision' needs 'checkpoint' (a hub id)")

    # --- the checkpoint --------------------------------------------------------------------
    def _read_checkpoint(self, root: Path) -> None:
        h = hashlib.sha256()
        cfg_path = root / POLICY_CONFIG
        if cfg_path.is_file():
            feats = _json(cfg_path).get("input_features")
            if isinstance(feats, Mapping):
                try:
                    self.input_features = {str(k): (str(v["type"]), tuple(int(n) for n in v["shape"]))
                                           for k, v in feats.items()}
                except (KeyError, TypeError, ValueError):
                    raise BackendError(f"{WHO}: {cfg_path}: field 'input_features' must map keys to "
                                       "{type, shape}") from None
        pre_path = root / PREPROCESSOR
        if not pre_path.is_file():
            self._digest = h.hexdigest()[:16]
            return
        pipeline = _json(pre_path)
        steps = pipeline.get("steps") if isinstance(pipeline, Mapping) else None
        if not isinstance(steps, list):
            raise BackendError(f"{WHO}: {pre_path}: field 'steps' must be a list")
        h.update(json.dumps(steps, sort_keys=True).encode())
        if self.pipeline == "lerobot" or (self.pipeline == "auto" and lerobot_importable()):
            for step in steps:  # the statistics enter the digest as in the built-in path
                if isinstance(step, Mapping) and step.get("state_file"):
                    path = root / str(step["state_file"])
                    if not path.is_file():
                        raise BackendError(f"{WHO}: {pre_path}: its state_file {path} is missing")
                    h.update(path.read_bytes())
            self._lerobot = self._load_lerobot(root, steps)
            self.steps = self._rename_steps(steps, pre_path)
            self._digest = h.hexdigest()[:16]
            return
        for i, step in enumerate(steps):
            name = str(step.get("registry_name") or step.get("class") or "") if isinstance(step, Mapping) else ""
            where = f"{pre_path} step {i} ({name or '?'})"
            config = step.get("config") or {} if isinstance(step, Mapping) else {}
            if name in NOTHING_TO_DO:
                continue
            if name == "rename_observations_processor":
                rename = config.get("rename_map") or {}
                if not isinstance(rename, Mapping):
                    raise BackendError(f"{WHO}: {where}: field 'rename_map' must be a table")
                if rename:
                    self.steps.append(("rename", {str(k): str(v) for k, v in rename.items()}))
            elif name == "normalizer_processor":
                stats = self._read_stats(root, step.get("state_file"), where, h)
                self.steps.append(("normalize", _Normalizer(config, stats, where)))
            else:
                raise BackendError(f"{WHO}: {where}: roboart's LeRobot preprocess applies only "
                                   f"{', '.join(APPLIED + NOTHING_TO_DO)} without lerobot; install lerobot "
                                   "(0.7: Python >= 3.12) to run the checkpoint's whole pipeline with LeRobot's own "
                                   "code, or write a preprocess of your own for this policy")
        self._digest = h.hexdigest()[:16]

    @staticmethod
    def _rename_steps(steps: list[Any], where: Path) -> list[tuple[str, Any]]:
        """The rename maps alone: the input_features check looks at the keys after them."""
        out = []
        for step in steps:
            if isinstance(step, Mapping) and step.get("registry_name") == "rename_observations_processor":
                rename = (step.get("config") or {}).get("rename_map") or {}
                if not isinstance(rename, Mapping):
                    raise BackendError(f"{WHO}: {where}: field 'rename_map' must be a table")
                out.append(("rename", {str(k): str(v) for k, v in rename.items()}))
        return out

    def _load_lerobot(self, root: Path, steps: list[Any]) -> Any:
        """LeRobot's own PolicyProcessorPipeline from the saved file, its device step on ``device``."""
        from lerobot.processor import PolicyProcessorPipeline

        overrides = {}
        for step in steps:
            name = step.get("registry_name") if isinstance(step, Mapping) else None
            if name == "device_processor":
                overrides[name] = {"device": self.device}
        try:
            return PolicyProcessorPipeline.from_pretrained(str(root), config_filename=PREPROCESSOR,
                                                           local_files_only=True, overrides=overrides or None)
        except Exception as exc:  # lerobot's own loader: a missing tokenizer, an unknown step, ...
            msg = " ".join(str(exc).split())[:400] or type(exc).__name__
            raise BackendError(f"{WHO}: {root / PREPROCESSOR}: lerobot could not load it ({type(exc).__name__}: "
                               f"{msg})") from None

    @staticmethod
    def _read_stats(root: Path, state_file: Any, where: str, h: Any) -> dict[str, dict[str, Any]]:
        if not state_file:
            return {}  # a normaliser saved without statistics normalises nothing (as LeRobot's)
        require_package("safetensors", "dev", "safetensors")
        from safetensors import SafetensorError
        from safetensors.torch import load_file

        path = root / str(state_file)
        if not path.is_file():
            raise BackendError(f"{WHO}: {where}: its state_file {path} is missing")
        try:
            flat = load_file(str(path))
        except (SafetensorError, OSError) as exc:
            raise BackendError(f"{WHO}: {path}: unreadable statistics ({' '.join(str(exc).split())})") from None
        h.update(path.read_bytes())
        stats: dict[str, dict[str, Any]] = {}
        for flat_key, tensor in flat.items():
            key, _, stat = flat_key.rpartition(".")  # "observation.state.mean" -> ("observation.state", "mean")
            if not key:
                raise BackendError(f"{WHO}: {path}: tensor {flat_key!r} is not named <feature>.<statistic>")
            stats.setdefault(key, {})[stat] = tensor.float()
        return stats

    # --- the batch -------------------------------------------------------------------------
    def _camera_keys(self, obs: Observation) -> dict[str, str]:
        if self.cameras is None:
            visual = [k for k, (kind, _) in (self.input_features or {}).items() if kind == "VISUAL"]
            renamed = {dst: src for kind, arg in self.steps if kind == "rename" for src, dst in arg.items()}
            by_name = {}
            for key in visual:  # the dataset key a policy's image feature came from, and its reader's camera name
                for source in (key, renamed.get(key)):
                    if source:
                        by_name.setdefault(default_camera_name(source), source)
            return {name: by_name.get(name, CAMERA_PREFIX + name) for name in obs.images}
        missing = [c for c in self.cameras if c not in obs.images]
        if missing:
            raise BackendError(f"{WHO}: observation {obs.id}: no camera {missing[0]!r} (field 'cameras'); it has "
                               f"{', '.join(obs.images) or 'none'}")
        return dict(self.cameras)

    def __call__(self, observations: Sequence[Observation]) -> tuple[dict[str, Any]]:
        import torch

        obs = list(observations)
        if not obs:
            raise BackendError(f"{WHO}: no observations")
        keys = self._camera_keys(obs[0])
        with_state = any(o.proprio is not None for o in obs)
        columns: dict[str, list[np.ndarray]] = {k: [] for k in keys.values()}
        states: list[np.ndarray] = []
        for o in obs:
            if self._camera_keys(o) != keys:
                raise BackendError(f"{WHO}: observation {o.id} has cameras {', '.join(o.images)}, the batch's "
                                   f"first {', '.join(keys)}: give a 'cameras' table")
            for name, key in keys.items():
                columns[key].append(o.images[name])
            if with_state:
                if o.proprio is None:
                    raise BackendError(f"{WHO}: observation {o.id} has no proprio (observation.state) and others do")
                states.append(np.asarray(o.proprio, dtype=np.float32).reshape(-1))
        batch: dict[str, Any] = {}
        extra = obs[0].metadata.get(FEATURES_META) or {}
        for key in extra:
            rows = []
            for o in obs:
                value = (o.metadata.get(FEATURES_META) or {}).get(key)
                if value is None:
                    raise BackendError(f"{WHO}: observation {o.id} has no {key!r} and {obs[0].id} has")
                rows.append(np.asarray(value, dtype=np.float32).reshape(-1))
            if len({r.shape for r in rows}) > 1:
                raise BackendError(f"{WHO}: observations {obs[0].id}..: {key!r} of different lengths in one batch")
            batch[key] = torch.from_numpy(np.stack(rows))  # (B, D)
        for key, images in columns.items():
            x = torch.from_numpy(np.ascontiguousarray(np.stack(images)))  # (B, H, W, 3) uint8
            batch[key] = x.permute(0, 3, 1, 2).float().div_(255.0)  # (B, 3, H, W) in [0, 1]
        if with_state:
            if len({s.shape for s in states}) > 1:
                raise BackendError(f"{WHO}: observations {obs[0].id}..: proprio of different lengths in one batch")
            batch[STATE_KEY] = torch.from_numpy(np.stack(states))  # (B, D)
        task = [(o.instruction.text or "") if o.instruction is not None else "" for o in obs]
        if self._lerobot is not None:
            keep = set(self._select({self._renamed(k): v for k, v in batch.items()}, obs))  # checked
            raw = {k: v for k, v in batch.items() if self.input_features is None or self._renamed(k) in keep}
            raw[TASK_KEY] = task
            try:
                return (self._lerobot(raw),)
            except Exception as exc:  # a step of the user's pipeline failed on this batch
                msg = " ".join(str(exc).split())[:400] or type(exc).__name__
                raise BackendError(f"{WHO}: observation {obs[0].id}: lerobot's preprocessor of {self.checkpoint} "
                                   f"failed ({type(exc).__name__}: {msg})") from None
        for kind, arg in self.steps:
            if kind == "rename":
                batch = {arg.get(k, k): v for k, v in batch.items()}
        batch = self._select(batch, obs)
        for kind, arg in self.steps:
            if kind == "normalize":
                batch = arg(batch)
        batch[TASK_KEY] = task
        return (batch,)

    def _renamed(self, key: str) -> str:
        for kind, arg in self.steps:
            if kind == "rename":
                key = arg.get(key, key)
        return key

    def _select(self, batch: dict[str, Any], obs: list[Observation]) -> dict[str, Any]:
        """Only the keys config.json's input_features name, each checked against its shape."""
        if self.input_features is None:
            return batch
        out = {}
        for key, (kind, shape) in self.input_features.items():
            if key not in batch:
                have = ", ".join(sorted(batch)) or "nothing"
                hint = (" (map a camera to it with cameras = { <camera> = \"" + key + "\" })"
                        if kind == "VISUAL" else "")
                raise BackendError(f"{WHO}: observation {obs[0].id}: the policy reads {key!r} ({kind}, "
                                   f"{self.checkpoint}/{POLICY_CONFIG} input_features) and the observations give "
                                   f"{have}{hint}")
            got = tuple(batch[key].shape[1:])
            if shape and got != shape:
                raise BackendError(f"{WHO}: observation {obs[0].id}: {key!r} is {got}, the policy's "
                                   f"{POLICY_CONFIG} says {shape}")
            out[key] = batch[key]
        return out

    def config(self) -> dict[str, Any]:
        cfg = {"checkpoint": self.checkpoint, "revision": self.revision, "cameras": self.cameras,
               "steps": self._digest}
        if self._lerobot is not None:  # only then: the built-in path's cache keys stay as they were
            import lerobot

            cfg["pipeline"] = f"lerobot {getattr(lerobot, '__version__', '?')} on {self.device}"
        return cfg
