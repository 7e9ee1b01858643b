"""Policy embedders: observations -> the latent the policy's diffusion head is conditioned on."""
from .base import EMBEDDERS, PolicyEmbedder

__all__ = ["EMBEDDERS", "PolicyEmbedder"]
