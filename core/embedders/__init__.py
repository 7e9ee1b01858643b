"""Policy embedders: observations -> the latent the policy's diffusion head is conditioned on."""
from .base import EMBEDDERS, PolicyEmbedder

# Registered by dotted path: nothing heavy (torch, checkpoints) is imported until one is used.
# The sample policies' embedder ("policy") lives in roboart.sim and comes in as any third-party
# backend does, through the "roboart.embedders" entry point group (pyproject.toml).
EMBEDDERS.register("torch-hook", "roboart.core.embedders.torch_hook:TorchHookEmbedder")

__all__ = ["EMBEDDERS", "PolicyEmbedder"]
