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
strings (an ``nn.Module`` instance or a zero-argument factory returning one)::

    [[policies]]
    name = "mine"
    embedder = "torch-hook"
    params = { module = "mypolicy:load_policy", preprocess = "mypolicy:preprocess", layer = "encoder.proj" }

**A config file is code: run only configs you trust.** ``module`` and ``preprocess`` import the
module they name and call what it holds, with the user's permissions, exactly as ``import`` would:
that is what makes it a plugin, and why a config from someone else deserves the same review as
their Python.

Behaviour:

- ``preprocess(observations)`` returns a tensor (called as ``module(x)``), a tuple/list (``module(*x)``)
  or a dict (``module(**x)``); tensors are moved to ``device``. ``method`` names another method to
  call instead of ``forward`` (e.g. ``"encode"``); the hook fires wherever the submodule runs.
- The submodule's output is captured with a forward hook; a tuple/list output contributes its first
  element, a dict-like output its ``last_hidden_state`` or else its first value.
- ``reduce``: ``"flatten"`` (B, ...) -> (B, prod(...)), the paper's choice for token sets (515 x 513
  -> 264,195); ``"mean"`` averages tokens (B, T, C) -> (B, C) or pools a feature map
  (B, C, H, W) -> (B, C); ``"cls"`` takes the first token (B, T, C) -> (B, C); ``"none"`` requires
  the output to be (B, D) already.
- ``stop_early`` (default True) stops the forward pass as soon as the layer has run, so that the
  rest of the network (e.g. a diffusion head's denoising loop) is not computed.
- Batches of ``batch_size``, under ``torch.inference_mode()``, with the module in ``eval()`` mode
  (on ``device``): deterministic for deterministic modules.
- ``dim`` (D) is None until the first batch has been embedded, then fixed; a later batch of another
  size is an error. ``config()`` (part of the run store's cache key) holds the module class, a
  hash of its weights, the layer, reduction, preprocessing and method, but not ``dim``.
"""
from __future__ import annotations

import difflib
import hashlib
import importlib
from typing import Any, Callable, Sequence

import numpy as np

from ..devices import check_device
from ..observations import Observation
from ..registry import BackendError, require_package
from .base import PolicyEmbedder

REDUCTIONS = ("flatten", "mean", "cls", "none")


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
        obj = importlib.import_module(mod)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as exc:
        raise BackendError(f"torch-hook: cannot import {what} {target!r} ({exc})") from None
    return obj


def _qualname(obj: Any) -> str:
    t = obj if isinstance(obj, type) or callable(obj) and hasattr(obj, "__qualname__") else type(obj)
    return f"{getattr(t, '__module__', '?')}.{getattr(t, '__qualname__', type(t).__name__)}"


class TorchHookEmbedder(PolicyEmbedder):
    """Embeddings = a named submodule's output, flattened or pooled (see the module docstring)."""

    name = "torch-hook"

    def __init__(self, module: Any, layer: str, preprocess: Callable[[list[Observation]], Any] | str,
                 reduce: str = "flatten", batch_size: int = 32, device: str = "cpu",
                 method: str | None = None, stop_early: bool = True) -> None:
        torch = require_package("torch", "dev", "torch")
        if reduce not in REDUCTIONS:
            raise BackendError(f"torch-hook: reduce must be one of {', '.join(REDUCTIONS)}, got {reduce!r}")
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise BackendError(f"torch-hook: batch_size must be an integer >= 1, got {batch_size!r}")
        check_device(device, "torch-hook")
        self._module_spec = module if isinstance(module, str) else None
        obj = _resolve(module, "module")
        if not isinstance(obj, torch.nn.Module) and callable(obj):
            obj = obj()
        if not isinstance(obj, torch.nn.Module):
            raise BackendError(f"torch-hook: module must be a torch.nn.Module (or a factory of one), "
                               f"got {type(obj).__name__}")
        self._preprocess_spec = preprocess if isinstance(preprocess, str) else None
        self.preprocess = _resolve(preprocess, "preprocess")
        if not callable(self.preprocess):
            raise BackendError("torch-hook: preprocess must be callable: list[Observation] -> module input")
        self.module = obj.to(device).eval()
        self.layer, self.reduce, self.batch_size, self.device = layer, reduce, batch_size, device
        self.method, self.stop_early = method, bool(stop_early)
        self.submodule = self._find_layer(layer)
        if method is not None and not callable(getattr(self.module, method, None)):
            raise BackendError(f"torch-hook: the module {type(self.module).__name__} has no method {method!r}")
        self.dim: int | None = None
        self._weights_hash: str | None = None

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

    @staticmethod
    def _first(out: Any) -> Any:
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
            raise BackendError(f"torch-hook: layer output is a {type(out).__name__}, not a tensor")
        return out

    def _reduce(self, t: Any, b: int) -> Any:
        if t.ndim == 0 or t.shape[0] != b:
            raise BackendError(f"torch-hook: layer {self.layer!r} output has shape {tuple(t.shape)}; "
                               f"expected the batch ({b}) first")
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

        def hook(_mod: Any, _inp: Any, out: Any) -> None:
            if not captured:
                captured.append(self._first(out))
                if self.stop_early:
                    raise _Captured

        inputs = self._to_device(self.preprocess(batch))
        fn = getattr(self.module, self.method) if self.method else self.module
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
        return {"name": self.name, "module": self._module_spec or _qualname(self.module),
                "weights": self.weights_hash(), "layer": self.layer, "reduce": self.reduce,
                "preprocess": self._preprocess_spec or _qualname(self.preprocess), "method": self.method}
