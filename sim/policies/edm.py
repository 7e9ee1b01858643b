"""Continuous-time diffusion after Karras et al. 2022 (EDM), and a transformer-decoder denoiser.

- Preconditioning: D(x; sigma) = c_skip x + c_out F(c_in x; c_noise, context) with
  c_skip = sd^2 / (s^2 + sd^2), c_out = s sd / sqrt(s^2 + sd^2), c_in = 1 / sqrt(s^2 + sd^2),
  c_noise = ln(s) / 4 (sd = sigma_data).
- Training: ln(sigma) ~ N(p_mean, p_std^2); loss weight lambda = (s^2 + sd^2) / (s sd)^2.
- Sampling: Karras sigma schedule (sigma_max -> sigma_min, rho) followed by 0, Heun's 2nd-order
  method on the probability-flow ODE (deterministic given the initial noise): N steps cost
  2N - 1 network calls.
"""
from __future__ import annotations

import math

import torch
from torch import nn


class SigmaEmbedding(nn.Module):
    """Fourier features of c_noise -> MLP -> (B, d)."""

    def __init__(self, d_model: int, n_freq: int = 16) -> None:
        super().__init__()
        self.register_buffer("freqs", torch.exp(torch.linspace(0.0, math.log(100.0), n_freq)), persistent=False)
        self.mlp = nn.Sequential(nn.Linear(2 * n_freq, d_model), nn.GELU(), nn.Linear(d_model, d_model))

    def forward(self, c_noise: torch.Tensor) -> torch.Tensor:
        ang = c_noise[:, None] * self.freqs[None]  # (B, F)
        return self.mlp(torch.cat([ang.sin(), ang.cos()], dim=-1))


class Denoiser(nn.Module):
    """F(x, c_noise, context): noisy action tokens + sigma embedding, alternating self-attention
    and cross-attention to the context tokens (a transformer decoder), -> (B, L, A)."""

    def __init__(self, dim: int, length: int, d_model: int, layers: int, heads: int) -> None:
        super().__init__()
        self.inp = nn.Linear(dim, d_model)
        self.pos = nn.Parameter(torch.randn(1, length, d_model) * 0.02)
        self.sigma = SigmaEmbedding(d_model)
        layer = nn.TransformerDecoderLayer(d_model, heads, 2 * d_model, dropout=0.0, batch_first=True,
                                           norm_first=True, activation="gelu")
        self.decoder = nn.TransformerDecoder(layer, layers)
        self.norm = nn.LayerNorm(d_model)
        self.out = nn.Linear(d_model, dim)

    def forward(self, x: torch.Tensor, c_noise: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        # x (B, L, A), c_noise (B,), context (B, N, d) -> (B, L, A)
        h = self.inp(x) + self.pos + self.sigma(c_noise)[:, None, :]
        h = self.decoder(h, context)
        return self.out(self.norm(h))


class EDM(nn.Module):
    """Preconditioned denoiser D, the EDM training loss and the Heun sampler around a Denoiser."""

    def __init__(self, net: Denoiser, sigma_data: float = 1.0, sigma_min: float = 0.002,
                 sigma_max: float = 80.0, rho: float = 7.0, p_mean: float = -1.2, p_std: float = 1.2) -> None:
        super().__init__()
        self.net = net
        self.sigma_data, self.sigma_min, self.sigma_max, self.rho = sigma_data, sigma_min, sigma_max, rho
        self.p_mean, self.p_std = p_mean, p_std

    def denoise(self, x: torch.Tensor, sigma: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        # x (B, L, A), sigma (B,) -> D(x; sigma) (B, L, A)
        sd = self.sigma_data
        s = sigma[:, None, None]
        c_skip = sd ** 2 / (s ** 2 + sd ** 2)
        c_out = s * sd / (s ** 2 + sd ** 2).sqrt()
        c_in = 1.0 / (s ** 2 + sd ** 2).sqrt()
        c_noise = sigma.log() / 4.0
        return c_skip * x + c_out * self.net(c_in * x, c_noise, context)

    def loss(self, x0: torch.Tensor, context: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        """Weighted denoising loss on clean targets x0 (B, L, A); ``weight`` (B,) masks samples."""
        b = x0.shape[0]
        sigma = (torch.randn(b, device=x0.device) * self.p_std + self.p_mean).exp()  # (B,)
        noisy = x0 + torch.randn_like(x0) * sigma[:, None, None]
        lam = (sigma ** 2 + self.sigma_data ** 2) / (sigma * self.sigma_data) ** 2
        per = ((self.denoise(noisy, sigma, context) - x0) ** 2).mean(dim=(1, 2)) * lam  # (B,)
        if weight is None:
            return per.mean()
        return (per * weight).sum() / weight.sum().clamp_min(1.0)

    def schedule(self, steps: int, device: torch.device | None = None) -> torch.Tensor:
        """Karras et al. sigmas t_0 > ... > t_{N-1} = sigma_min, then t_N = 0: (N + 1,)."""
        i = torch.arange(steps, dtype=torch.float64)
        inv = 1.0 / self.rho
        t = (self.sigma_max ** inv + i / max(steps - 1, 1) * (self.sigma_min ** inv - self.sigma_max ** inv)) ** self.rho
        return torch.cat([t, torch.zeros(1, dtype=torch.float64)]).float().to(device)

    @torch.no_grad()
    def sample(self, context: torch.Tensor, shape: tuple[int, int], steps: int,
               generator: torch.Generator | None = None) -> torch.Tensor:
        """Heun sampler: (B, L, A) samples given context (B, N, d); deterministic for a seeded generator."""
        b = context.shape[0]
        t = self.schedule(steps, context.device)
        x = torch.randn((b, *shape), generator=generator, device=context.device) * t[0]
        for i in range(steps):
            t_cur, t_next = t[i], t[i + 1]
            d_cur = (x - self.denoise(x, t_cur.expand(b), context)) / t_cur
            x_next = x + (t_next - t_cur) * d_cur
            if t_next > 0:  # 2nd-order correction (skipped on the last step to sigma = 0)
                d_next = (x_next - self.denoise(x_next, t_next.expand(b), context)) / t_next
                x_next = x + (t_next - t_cur) * 0.5 * (d_cur + d_next)
            x = x_next
        return x
