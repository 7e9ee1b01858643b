"""The two sample visuomotor policies of the sim cell (paper appendix C, scaled to a CPU).

- ``hybrid`` (pi_hyb): waypoint + dense-trajectory diffusion heads and a mode classifier.
- ``diffusion`` (pi_dfn): the trajectory diffusion head only.

Entry points: :func:`load_policy` (a checkpoint -> sim Controller), :class:`PolicyCheckpointEmbedder`
(the red-teaming embedding), ``PolicyNet.from_pretrained(DIR)`` (the loader a torch-hook ``factory``
names, as for a user's policy), ``roboart.sim.train`` (``roboart train``). Importing this package
does not import torch: the checkpoint format, the configuration and the embedder's class are
torch-free until a model is built (a cached ``roboart run`` never builds one); ``PolicyNet``,
``PolicyController`` and ``load_policy`` import it when first named.
"""
from .checkpoint import load_model, read_meta, save_checkpoint
from .config import ARCHS, FORMAT_VERSION, Normalization, PolicyNetConfig, PolicyError
from .embedder import PolicyCheckpointEmbedder

_LAZY = {"PolicyController": ".controller", "load_policy": ".controller", "PolicyNet": ".model"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = ["ARCHS", "FORMAT_VERSION", "Normalization", "PolicyCheckpointEmbedder", "PolicyNetConfig",
           "PolicyController", "PolicyError", "PolicyNet", "load_model", "load_policy", "read_meta",
           "save_checkpoint"]
