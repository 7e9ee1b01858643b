"""The two sample visuomotor policies of the sim cell (paper appendix C, scaled to a CPU).

- ``hybrid`` (pi_hyb): waypoint + dense-trajectory diffusion heads and a mode classifier.
- ``diffusion`` (pi_dfn): the trajectory diffusion head only.

Entry points: :func:`load_policy` (a checkpoint -> sim Controller), :class:`PolicyCheckpointEmbedder`
(the red-teaming embedding), ``PolicyNet.from_pretrained(DIR)`` (the loader a torch-hook ``factory``
names, as for a user's policy), ``roboart.sim.train`` (``roboart train``). Importing this package
imports torch.
"""
from .checkpoint import load_model, read_meta, save_checkpoint
from .config import ARCHS, FORMAT_VERSION, Normalization, PolicyNetConfig, PolicyError
from .controller import PolicyController, load_policy
from .embedder import PolicyCheckpointEmbedder
from .model import PolicyNet

__all__ = ["ARCHS", "FORMAT_VERSION", "Normalization", "PolicyCheckpointEmbedder", "PolicyNetConfig",
           "PolicyController", "PolicyError", "PolicyNet", "load_model", "load_policy", "read_meta",
           "save_checkpoint"]
