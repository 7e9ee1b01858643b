"""Policy embedders: observations -> the latent the policy's diffusion head is conditioned on."""
from .base import EMBEDDERS, PolicyEmbedder

# Registered by dotted path: nothing heavy (torch, checkpoints) is imported until one is used.
EMBEDDERS.register("torch-hook", "roboart.core.embedders.torch_hook:TorchHookEmbedder")
EMBEDDERS.register("policy", "roboart.sim.policies:PolicyCheckpointEmbedder")

__all__ = ["EMBEDDERS", "PolicyEmbedder"]
