"""Observation encoders shared by both policies (appendix C, "Vision/Instruction encoder").

- :class:`ImageEncoder`: a small CoordConv network per camera, then :class:`TokenLearner`
  (learned spatial attention maps, each pooling the feature map into one token).
- :class:`KeypointPatchEncoder`: crops the ``patch_size`` x ``patch_size`` patch around the
  instruction keypoint in the overhead image and encodes it with a coordinate-convolution net
  whose coordinate channels are the patch pixels' *absolute* image coordinates, so the token
  carries both what the target looks like and where it is.
- :class:`ProprioEncoder`: an MLP with one hidden layer.

Images enter as float tensors (B, 3, H, W) in [0, 1].
"""
from __future__ import annotations

import math

import torch
from torch import nn


def coord_channels(b: int, h: int, w: int, device: torch.device) -> torch.Tensor:
    """(B, 2, H, W) pixel coordinates normalised to [-1, 1] (x first, then y)."""
    ys = torch.linspace(-1.0, 1.0, h, device=device)
    xs = torch.linspace(-1.0, 1.0, w, device=device)
    gy, gx = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([gx, gy]).unsqueeze(0).expand(b, 2, h, w)


class TokenLearner(nn.Module):
    """S learned attention maps over the feature map -> S tokens (Ryoo et al. 2021, softmax variant)."""

    def __init__(self, channels: int, n_tokens: int) -> None:
        super().__init__()
        self.attn = nn.Conv2d(channels, n_tokens, 1)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        # feats (B, C, h, w) -> tokens (B, S, C)
        a = self.attn(feats).flatten(2).softmax(dim=-1)  # (B, S, h*w), each map sums to 1
        return torch.einsum("bsn,bcn->bsc", a, feats.flatten(2))


class ImageEncoder(nn.Module):
    """CoordConv net: (B, 3, 96, 96) -> 8x8 patch embedding (as a ViT's stem) -> a 3x3 conv ->
    12x12 feature map -> TokenLearner -> (B, S, d)."""

    def __init__(self, d_model: int, n_tokens: int) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(5, 48, 8, stride=8), nn.GroupNorm(8, 48), nn.GELU(),           # 96 -> 12
            nn.Conv2d(48, 48, 3, padding=1), nn.GroupNorm(8, 48), nn.GELU(),          # 12 -> 12
            nn.Conv2d(48, d_model, 1),
        )
        self.tokens = TokenLearner(d_model, n_tokens)

    def forward(self, img: torch.Tensor) -> torch.Tensor:
        b, _, h, w = img.shape
        x = torch.cat([img * 2.0 - 1.0, coord_channels(b, h, w, img.device)], dim=1)  # (B, 5, H, W)
        return self.tokens(self.net(x))  # (B, S, d)


def crop_patches(img: torch.Tensor, keypoint: torch.Tensor, size: int) -> torch.Tensor:
    """Patches (B, 5, size, size): RGB in [-1, 1] (zero outside the image) + absolute coordinates.

    ``keypoint`` (B, 2) is (x, y) in pixels of ``img`` (B, 3, H, W); the patch is centred on it.
    """
    b, _, h, w = img.shape
    off = torch.arange(size, device=img.device) - size // 2  # (P,)
    cx = keypoint[:, 0].round().long()[:, None] + off  # (B, P) column indices
    cy = keypoint[:, 1].round().long()[:, None] + off  # (B, P) row indices
    valid = ((cx >= 0) & (cx < w))[:, None, :] & ((cy >= 0) & (cy < h))[:, :, None]  # (B, P, P)
    bi = torch.arange(b, device=img.device)[:, None, None]
    rgb = img.permute(0, 2, 3, 1)[bi, cy.clamp(0, h - 1)[:, :, None], cx.clamp(0, w - 1)[:, None, :]]  # (B,P,P,3)
    rgb = (rgb * 2.0 - 1.0) * valid[..., None]
    gx = (cx.float() / max(w - 1, 1) * 2.0 - 1.0)[:, None, :].expand(b, size, size)
    gy = (cy.float() / max(h - 1, 1) * 2.0 - 1.0)[:, :, None].expand(b, size, size)
    return torch.cat([rgb.permute(0, 3, 1, 2), gx[:, None], gy[:, None]], dim=1)


def fourier(x: torch.Tensor, n_freq: int) -> torch.Tensor:
    """(B, k) values in about [-1, 1] -> (B, 2 k n_freq) sin/cos at frequencies pi * 2^i."""
    f = math.pi * 2.0 ** torch.arange(n_freq, device=x.device, dtype=x.dtype)  # (F,)
    ang = (x[..., None] * f).flatten(-2)  # (B, k F)
    return torch.cat([ang.sin(), ang.cos()], dim=-1)


class FourierFeatures(nn.Module):
    """Multi-frequency sin/cos of coordinates -> d, zero-initialised (adds precision to a token)."""

    def __init__(self, k: int, d_model: int, n_freq: int) -> None:
        super().__init__()
        self.n_freq = n_freq
        self.proj = nn.Linear(2 * k * n_freq, d_model)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.proj(fourier(x, self.n_freq))


class KeypointPatchEncoder(nn.Module):
    """Coordinate convolution on the keypoint patch -> one instruction token (B, 1, d)."""

    def __init__(self, d_model: int, patch_size: int, n_freq: int = 0) -> None:
        super().__init__()
        self.patch_size = patch_size
        self.net = nn.Sequential(
            nn.Conv2d(5, 32, 3, stride=2, padding=1), nn.GELU(),   # P -> P/2
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.GELU(),  # -> P/4
            nn.Conv2d(64, 64, 3, stride=2, padding=1), nn.GELU(),  # -> P/8
            nn.Flatten(), nn.Linear(64 * (patch_size // 8) ** 2, d_model),
        )
        # the keypoint itself, so the location survives even when the patch is mostly off-image;
        # Fourier features of it give the token sub-pixel precision
        self.where = nn.Linear(2, d_model)
        self.where_ff = FourierFeatures(2, d_model, n_freq) if n_freq else None

    def forward(self, img: torch.Tensor, keypoint: torch.Tensor) -> torch.Tensor:
        _, _, h, w = img.shape
        patch = crop_patches(img, keypoint, self.patch_size)  # (B, 5, P, P)
        kp = keypoint / torch.tensor([max(w - 1, 1), max(h - 1, 1)], device=img.device) * 2.0 - 1.0
        tok = self.net(patch) + self.where(kp)
        if self.where_ff is not None:
            tok = tok + self.where_ff(kp)
        return tok.unsqueeze(1)  # (B, 1, d)


class ProprioEncoder(nn.Module):
    """MLP with a single hidden layer (appendix C): (B, P) normalised -> (B, 1, d)."""

    def __init__(self, proprio_dim: int, d_model: int, n_freq: int = 0) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(proprio_dim, 2 * d_model), nn.GELU(), nn.Linear(2 * d_model, d_model))
        # Fourier features of the (standardised, scaled to ~[-1, 1]) proprio for precision
        self.ff = FourierFeatures(proprio_dim, d_model, n_freq) if n_freq else None

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        tok = self.net(proprio)
        if self.ff is not None:
            tok = tok + self.ff(proprio / 3.0)
        return tok.unsqueeze(1)
