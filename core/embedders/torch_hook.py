"""A policy embedder for any ``torch.nn.Module``: the output of a named submodule, via a forward hook.

This is how most users plug their own policy into roboart (paper section 4.2: "a common choice is
to use the output of an intermediate layer of the network")::

    import torch
    from roboart.core.embedders.torch_hook import TorchHookEmbedder

    policy = MyPolicy.load("ckpt/")                      # any nn.Module

    def preprocess(observations):                        # list[Observation] -> the module's input
        x = torch.stack([torch.from_numpy(o.images["overhead"]) for o in observations])  # (B, H, W, 3)
        return x.permute(0, 3, 1, 2).float() / 255.0                                      # (B, 3, H, W)

    emb = TorchHookEmbedder(policy, layer="encoder.proj", preprocess=preprocess, reduce="flatten")
    X = emb.embed(observations)                          # (B, D) float32; emb.dim == D from now on

In a run config (``roboart run``), give the module and the preprocessing as ``"package.module:attr"``
strings: ``module`` (an ``nn.Module`` instance or a zero-argument factory returning one), or
``factory`` with ``factory_args`` / ``factory_kwargs`` (a loader such as ``Policy.from_pretrained``)::

    [[policies]]
    name = "mine"
    embedder = "torch-hook"
    params = { module = "mypolicy:load_policy", preprocess = "mypolicy:preprocess", layer = "encoder.proj" }

    [[policies]]                                         # a LeRobot checkpoint (README: "your own LeRobot policy")
    name = "act"
    embedder = "torch-hook"
    [policies.params]
    factory = "lerobot.policies.act.modeling_act:ACTPolicy.from_pretrained"
    factory_args = ["/ckpt/act/pretrained_model"]
    method = "predict_action_chunk"
    preprocess = "roboart.core.embedders.lerobot_preprocess:LeRobotPreprocess"
    preprocess_kwargs = { checkpoint = "/ckpt/act/pretrained_model" }
    layer = "model.encoder"
    batch_dim = 1                                        # ACT's encoder is sequence-first: (S, B, C)
    reduce = "mean"

**A config file is code: run only configs you trust.** ``module``, ``factory`` and ``preprocess``
import the module they name and call what it holds, with the user's permissions, exactly as
``import`` would: that is what makes it a plugin, and why a config from someone else deserves the
same review as their Python. ``factory_args`` and ``preprocess_kwargs`` are passed as written: a
relative path in them is relative to the working directory, not to the config file.

Behaviour:

- ``preprocess(observations)`` returns a tensor (called as ``module(x)``), a tuple/list (``module(*x)``)
  or a dict (``module(**x)``); tensors are moved to ``device``. A model that takes one batch dict
  (LeRobot's ``predict_action_chunk(batch)``) gets it from a 1-tuple ``(batch,)``. With
  ``preprocess_kwargs``, ``preprocess`` names a factory called as ``preprocess(**preprocess_kwargs)``
  that returns that callable (``lerobot_preprocess.LeRobotPreprocess``, the sample policies'
  ``roboart.sim.policies.inputs:CheckpointPreprocess``); if the callable has a ``config()`` method,
  its dict enters ``config()`` (e.g. the normalisation statistics' hash). ``preprocess = "lerobot"``
  is short for ``LeRobotPreprocess`` with ``checkpoint`` defaulting to ``factory_args[0]`` (the
  checkpoint's own saved processor pipeline, run by LeRobot where lerobot is installed).
- ``method`` names another method to call instead of ``forward``, dotted for an attribute's method
  (``"predict_action_chunk"``, ``"diffusion.generate_actions"``); the hook fires wherever the
  submodule runs. ``reset`` names a method called before every batch, for policies that keep state
  between calls (LeRobot's ``select_action`` runs the network only when its action queue is empty:
  ``method = "select_action"`` needs ``reset = "reset"``).
- ``capture``: ``"output"`` (default) is the submodule's output; ``"input"`` its first input (e.g. what
  an action head sees); ``"input:NAME"`` the argument of its ``forward`` called NAME, however it
  was passed (``"input:global_cond"``: a diffusion U-Net's conditioning). A tuple/list contributes its first element, a dict-like one its
  ``last_hidden_state`` or else its first value. ``batch_dim`` is the captured tensor's batch axis
  (1 for sequence-first transformers such as ACT's encoder, (S, B, C)); it is moved first.
- ``reduce``: ``"flatten"`` (B, ...) -> (B, prod(...)), the paper's choice for token sets (515 x 513
  -> 264,195); ``"mean"`` averages tokens (B, T, C) -> (B, C) or pools a feature map
  (B, C, H, W) -> (B, C); ``"cls"`` takes the first token (B, T, C) -> (B, C); ``"none"`` requires
  the output to be (B, D) already.
- ``stop_early`` (default True) stops the forward pass as soon as the layer has run, so that the
  rest of the network (e.g. a diffusion head's denoising loop) is not computed.
- Batches of ``batch_size``, under ``torch.inference_mode()``, with the module in ``eval()`` mode
  (on ``device``): deterministic for deterministic modules.
- ``dim`` (D) is None until the first batch has been embedded, then fixed; a later batch of another
  size is an error. ``config()`` (part of the run store's cache key) holds the module class (or the
  factory and its arguments), a hash of its weights, the layer, reduction, preprocessing and method,
  and the other fields where they differ from their defaults, but not ``dim``.
"""
from __future__ import annotations

import difflib
import hashlib
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..devices import check_device
from ..errors import RoboartError
from ..observations import Observation
from ..registry import BackendError, load_object, require_package
from .base import PolicyEmbedder

REDUCTIONS = ("flatten", "mean", "cls", "none")
# short names for preprocesses that ship with roboart; "lerobot" takes its checkpoint from factory_args[0]
PREPROCESS_ALIASES = {"lerobot": "roboart.core.embedders.lerobot_preprocess:LeRobotPreprocess"}
CAPTURES = ("output", "input")


class _Captured(Exception):
    """Raised by the hook to stop the forward pass once the layer's output is captured."""


def _resolve(target: Any, what: str) -> Any:
    """An object, or the attribute named by "package.module:attr" (called if it is a factory)."""
    if not isinstance(target, str):
        return target
    mod, _, attr = target.partition(":")
    if not mod or not attr:
        raise BackendError(f"torch-hook: {what} {target!r} must be 'package.module:attribute'")
    try:
        return load_object(target)
    except (ImportError, AttributeError) as exc:
        raise BackendError(f"torch-hook: cannot import {what} {target!r} ({exc})") from None


def _call(fn: Any, args: Sequence[Any], kwargs: Mapping[str, Any], what: str, spec: Any) -> Any:
    """``fn(*args, **kwargs)``; a failure is one BackendError line naming the field and the target."""
    try:
        return fn(*args, **kwargs)
    except RoboartError:
        raise
    except Exception as exc:  # a user's loader: any exception is theirs to read, in one line
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise BackendError(f"torch-hook: {what} {spec!r} failed ({type(exc).__name__}: {msg})") from None


def _attr_path(obj: Any, dotted: str) -> Any:
    """``obj.a.b`` for ``"a.b"``, or None when an attribute is missing."""
    for part in dotted.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            return None
    return obj


def _qualname(obj: Any) -> str:
    t = obj if isinstance(obj, type) or callable(obj) and hasattr(obj, "__qualname__") else type(obj)
    return f"{getattr(t, '__module__', '?')}.{getattr(t, '__qualname__', type(t).__name__)}"


class TorchHookEmbedder(PolicyEmbedder):
    """Embeddings = a named submodule's output, flattened or pooled (see the module docstring)."""

    name = "torch-hook"

    def __init__(self, module: Any = None, layer: str | None = None,
                 preprocess: Callable[[list[Observation]], Any] | str | None = None,
                 reduce: str = "flatten", batch_size: int = 32, device: str = "cpu",
                 method: str | None = None, stop_early: bool = True, factory: Any = None,
                 factory_args: Sequence[Any] | None = None, factory_kwargs: Mapping[str, Any] | None = None,
                 preprocess_kwargs: Mapping[str, Any] | None = None, reset: str | None = None,
                 capture: str = "output", batch_dim: int = 0) -> None:
        torch = require_package("torch", "dev", "torch")
        if reduce not in REDUCTIONS:
            raise BackendError(f"torch-hook: reduce must be one of {', '.join(REDUCTIONS)}, got {reduce!r}")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise BackendError(f"torch-hook: batch_size must be an integer >= 1, got {batch_size!r}")
        if not isinstance(capture, str) or capture.partition(":")[0] not in CAPTURES or capture.endswith(":") \
                or (capture.startswith("output") and capture != "output"):
            raise BackendError(f"torch-hook: field 'capture' must be one of {', '.join(CAPTURES)} or input:NAME, "
                               f"got {capture!r}")
        if isinstance(batch_dim, bool) or not isinstance(batch_dim, int) or batch_dim < 0:
            raise BackendError(f"torch-hook: field 'batch_dim' must be an integer >= 0, got {batch_dim!r}")
        if not isinstance(layer, str):
            raise BackendError(f"torch-hook: field 'layer' must be a submodule name ('' for the whole module), "
                               f"got {layer!r}")
        if preprocess is None:
            raise BackendError("torch-hook: field 'preprocess' is required: list[Observation] -> module input")
        for field, value in (("method", method), ("reset", reset)):
            if value is not None and (not isinstance(value, str) or not value):
                raise BackendError(f"torch-hook: field {field!r} must be a method name, got {value!r}")
        check_device(device, "torch-hook")
        self.factory_args = self._check_args(factory, factory_args, factory_kwargs)
        self.factory_kwargs = dict(factory_kwargs or {})
        if (module is None) == (factory is None):
            raise BackendError("torch-hook: give exactly one of 'module' (an nn.Module, or a zero-argument factory of "
                               "one) and 'factory' (called with factory_args / factory_kwargs)")
        spec = module if module is not None else factory
        self._module_spec = spec if isinstance(spec, str) else None
        if factory is not None:
            fn = _resolve(factory, "factory")
            if not callable(fn):
                raise BackendError(f"torch-hook: factory {factory!r} is a {type(fn).__name__}, not callable")
            obj = _call(fn, self.factory_args, self.factory_kwargs, "factory", factory)
        else:
            obj = _resolve(module, "module")
            if not isinstance(obj, torch.nn.Module) and callable(obj):
                obj = obj()
        if not isinstance(obj, torch.nn.Module):
            raise BackendError(f"torch-hook: {'factory' if factory is not None else 'module'} must give a "
                               f"torch.nn.Module (or be a factory of one), got {type(obj).__name__}")
        if preprocess_kwargs is not None and (not isinstance(preprocess_kwargs, Mapping)
                                              or not all(isinstance(k, str) for k in preprocess_kwargs)):
            raise BackendError(f"torch-hook: field 'preprocess_kwargs' must be a table of named arguments, "
                               f"got {preprocess_kwargs!r}")
        self.preprocess_kwargs = None if preprocess_kwargs is None else dict(preprocess_kwargs)
        self._preprocess_spec = preprocess if isinstance(preprocess, str) else None
        if isinstance(preprocess, str) and preprocess in PREPROCESS_ALIASES:
            self.preprocess_kwargs = dict(self.preprocess_kwargs or {})
            if preprocess == "lerobot" and "checkpoint" not in self.preprocess_kwargs and self.factory_args:
                self.preprocess_kwargs["checkpoint"] = self.factory_args[0]  # the checkpoint the factory loads
            preprocess = PREPROCESS_ALIASES[preprocess]
        self.preprocess = _resolve(preprocess, "preprocess")
        if self.preprocess_kwargs is not None:
            if not callable(self.preprocess):
                raise BackendError(f"torch-hook: preprocess {preprocess!r} must be a factory (called with "
                                   "preprocess_kwargs), got a " + type(self.preprocess).__name__)
            self.preprocess = _call(self.preprocess, (), self.preprocess_kwargs, "preprocess", preprocess)
        if not callable(self.preprocess):
            raise BackendError("torch-hook: preprocess must be callable: list[Observation] -> module input")
        self.module = obj.to(device).eval()
        self.layer, self.reduce, self.batch_size, self.device = layer, reduce, batch_size, device
        self.method, self.stop_early, self.reset = method, bool(stop_early), reset
        self.capture, self.batch_dim = capture, batch_dim
        self.submodule = self._find_layer(layer)
        self._input_arg = self._forward_parameter(capture.partition(":")[2]) if ":" in capture else None
        for field, name in (("method", method), ("reset", reset)):
            if name is not None and not callable(_attr_path(self.module, name)):
                raise BackendError(f"torch-hook: the module {type(self.module).__name__} has no method {name!r} "
                                   f"(field {field!r})")
        self.dim: int | None = None
        self._weights_hash: str | None = None

    def _forward_parameter(self, name: str) -> Any:
        """The signature that maps the layer's call arguments to ``name`` (checked to be one of them)."""
        import inspect

        try:
            sig = inspect.signature(self.submodule.forward)
        except (TypeError, ValueError):
            sig = None
        if sig is not None and name not in sig.parameters:
            raise BackendError(f"torch-hook: field 'capture': layer {self.layer!r} ({type(self.submodule).__name__}) "
                               f"has no argument {name!r}; its forward takes {', '.join(sig.parameters) or 'nothing'}")
        return name, sig

    @staticmethod
    def _check_args(factory: Any, args: Any, kwargs: Any) -> list[Any]:
        if factory is None:
            for field, value in (("factory_args", args), ("factory_kwargs", kwargs)):
                if value:
                    raise BackendError(f"torch-hook: field {field!r} needs 'factory' (the callable it is passed to)")
        if args is not None and not isinstance(args, (list, tuple)):
            raise BackendError(f"torch-hook: field 'factory_args' must be a list, got {args!r}")
        if kwargs is not None and (not isinstance(kwargs, Mapping) or not all(isinstance(k, str) for k in kwargs)):
            raise BackendError(f"torch-hook: field 'factory_kwargs' must be a table of named arguments, got {kwargs!r}")
        return list(args or [])

    # --- the layer ---------------------------------------------------------------------------
    def _find_layer(self, layer: str) -> Any:
        names = dict(self.module.named_modules())
        if layer in names:
            return names[layer]
        choices = [n for n in names if n]
        close = difflib.get_close_matches(layer, choices, n=5, cutoff=0.4)
        shown = close or choices[:20]
        hint = ("close names: " if close else "its submodules: ") + (", ".join(shown) or "none")
        raise BackendError(f"torch-hook: no submodule {layer!r} in {type(self.module).__name__} ({hint}; "
                           f"'' is the whole module)")

    # --- embedding ---------------------------------------------------------------------------
    def _to_device(self, x: Any) -> Any:
        import torch

        if isinstance(x, torch.Tensor):
            return x.to(self.device)
        if isinstance(x, np.ndarray):
            return torch.from_numpy(x).to(self.device)
        if isinstance(x, dict):
            return {k: self._to_device(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return type(x)(self._to_device(v) for v in x)
        return x

    def _first(self, out: Any) -> Any:
        import torch

        while not isinstance(out, torch.Tensor):
            if isinstance(out, (tuple, list)) and out:
                out = out[0]
            elif hasattr(out, "keys") and hasattr(out, "__getitem__"):
                keys = list(out.keys())
                if not keys:
                    break
                out = out["last_hidden_state"] if "last_hidden_state" in keys else out[keys[0]]
            else:
                break
        if not isinstance(out, torch.Tensor):
            raise BackendError(f"torch-hook: layer {self.layer!r} {self.capture} is a {type(out).__name__}, not a tensor")
        return out

    def _reduce(self, t: Any, b: int) -> Any:
        what = f"layer {self.layer!r} {self.capture}"
        if self.batch_dim:
            if t.ndim <= self.batch_dim:
                raise BackendError(f"torch-hook: {what} has shape {tuple(t.shape)}: no axis batch_dim={self.batch_dim}")
            t = t.movedim(self.batch_dim, 0)  # e.g. (S, B, C) -> (B, S, C)
        if t.ndim == 0 or t.shape[0] != b:
            where = f"on axis {self.batch_dim} (batch_dim)" if self.batch_dim else "first (or set batch_dim)"
            raise BackendError(f"torch-hook: {what} has shape {tuple(t.shape)}; expected the batch ({b}) {where}")
        if self.reduce == "flatten":
            return t.reshape(b, -1)  # (B, ...) -> (B, D)
        if self.reduce == "mean":
            if t.ndim == 2:
                return t
            if t.ndim == 3:
                return t.mean(dim=1)  # (B, T, C) -> (B, C)
            return t.mean(dim=tuple(range(2, t.ndim)))  # (B, C, H, W, ...) -> (B, C)
        if self.reduce == "cls":
            if t.ndim != 3:
                raise BackendError(f"torch-hook: reduce='cls' needs (B, T, C) tokens, got {tuple(t.shape)}")
            return t[:, 0]  # (B, C)
        if t.ndim != 2:
            raise BackendError(f"torch-hook: reduce='none' needs a (B, D) output, got {tuple(t.shape)}")
        return t

    def _embed_batch(self, batch: list[Observation]) -> np.ndarray:
        import torch

        captured: list[Any] = []

        def take(value: Any) -> None:
            if not captured:
                captured.append(self._first(value))
                if self.stop_early:
                    raise _Captured

        def hook(_mod: Any, _inp: Any, out: Any) -> None:
            take(out)

        def pre_hook(_mod: Any, args: Any, kwargs: Any) -> None:
            if self._input_arg is None:
                take(args[0] if args else next(iter(kwargs.values()), None))
                return
            name, sig = self._input_arg
            bound = sig.bind_partial(*args, **kwargs).arguments if sig is not None else kwargs
            take(bound.get(name))

        inputs = self._to_device(self.preprocess(batch))
        fn = _attr_path(self.module, self.method) if self.method else self.module
        if self.reset:
            _attr_path(self.module, self.reset)()  # a stateful policy starts every batch afresh
        if self.capture.startswith("input"):
            handle = self.submodule.register_forward_pre_hook(pre_hook, with_kwargs=True)
        else:
            handle = self.submodule.register_forward_hook(hook)
        try:
            with torch.inference_mode():
                try:
                    if isinstance(inputs, dict):
                        fn(**inputs)
                    elif isinstance(inputs, (tuple, list)):
                        fn(*inputs)
                    else:
                        fn(inputs)
                except _Captured:
                    pass
        finally:
            handle.remove()
        if not captured:
            raise BackendError(f"torch-hook: layer {self.layer!r} did not run during the forward pass")
        X = self._reduce(captured[0], len(batch)).detach().float().cpu().numpy()  # (B, D)
        if self.dim is None:
            self.dim = int(X.shape[1])
        elif X.shape[1] != self.dim:
            raise BackendError(f"torch-hook: layer {self.layer!r} gave D = {X.shape[1]}, earlier batches {self.dim}")
        return np.ascontiguousarray(X, dtype=np.float32)

    def embed(self, observations: Sequence[Observation]) -> np.ndarray:
        obs = list(observations)
        if not obs:
            return np.zeros((0, self.dim or 0), np.float32)
        parts = [self._embed_batch(obs[i:i + self.batch_size]) for i in range(0, len(obs), self.batch_size)]
        return np.concatenate(parts, axis=0)  # (B, D)

    # --- identity for the cache key ----------------------------------------------------------
    def weights_hash(self) -> str:
        """sha256 over the module's state dict (names, dtypes, shapes, bytes); computed once."""
        if self._weights_hash is None:
            import torch

            h = hashlib.sha256()
            for name, t in sorted(self.module.state_dict().items()):
                t = t.detach().cpu().contiguous()
                h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
                h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
            self._weights_hash = h.hexdigest()
        return self._weights_hash

    def config(self) -> dict[str, Any]:
        cfg = {"name": self.name, "module": self._module_spec or _qualname(self.module),
               "weights": self.weights_hash(), "layer": self.layer, "reduce": self.reduce,
               "preprocess": self._preprocess_spec or _qualname(self.preprocess), "method": self.method}
        # the newer fields only where set, so that the cache keys of existing configs stay the same
        extra = {"factory_args": self.factory_args, "factory_kwargs": self.factory_kwargs,
                 "preprocess_kwargs": self.preprocess_kwargs, "reset": self.reset,
                 "capture": None if self.capture == "output" else self.capture, "batch_dim": self.batch_dim}
        cfg.update({k: v for k, v in extra.items() if v})
        pre_config = getattr(self.preprocess, "config", None)
        if callable(pre_config):
            cfg["preprocess_config"] = pre_config()
        return cfg


def _advertised_signature() -> Any:
    """The constructor's signature as ``Registry.check`` reads it before any work is done (``roboart
    run`` checks every backend's parameter names first): ``layer`` and ``preprocess`` required.
    Python needs defaults for them, after the optional ``module``; the constructor checks them too."""
    import inspect

    params = list(inspect.signature(TorchHookEmbedder.__init__).parameters.values())[1:]  # without self
    required = [p.replace(kind=p.KEYWORD_ONLY, default=p.empty) for p in params if p.name in ("layer", "preprocess")]
    return inspect.Signature([p for p in params if p.name not in ("layer", "preprocess")] + required)


TorchHookEmbedder.__signature__ = _advertised_signature()  # type: ignore[attr-defined]
