"""The two sample policies as one module: encoders -> context fuser -> diffusion heads.

Token layout in the context fuser (N = n_cameras * S + 2, plus the readout token for hybrid)::

    [overhead tokens (S)] [wrist tokens (S)] [instruction (1)] [proprio (1)] ([readout (1)])

- ``hybrid`` (pi_hyb): the fused observation-instruction tokens (all but the readout) condition
  the trajectory diffusion head; the readout (waypoint-mode) token conditions the waypoint
  diffusion head and the mode classifier. Embedding: mean and max over the fused
  observation-instruction tokens, concatenated, (B, 2 * d_model).
- ``diffusion`` (pi_dfn): no readout token; only the trajectory head. Embedding: all fused
  context tokens flattened, (B, N * d_model).

The embedding is the output of the parameter-free submodule ``pool`` (so torch-hook can hook it:
``layer = "pool"``). ``PolicyNet.from_pretrained(DIR)`` loads a checkpoint (``config.json`` +
``model.safetensors``, checkpoint.py), the loader a torch-hook ``factory`` can name.

Inputs (a "batch" dict): overhead/wrist (B, 3, H, W) float in [0, 1], proprio (B, 5) raw,
keypoint (B, 2) overhead pixels. Training targets: action (B, horizon, 5) raw, waypoint (B, 5) raw
([x, y, z, yaw] target pose + the gripper command at that step),
mode (B,) 1 = dense (near-object) phase, 0 = waypoint phase.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from .config import Normalization, PolicyNetConfig
from .edm import EDM, Denoiser
from .encoders import ImageEncoder, KeypointPatchEncoder, ProprioEncoder


class ContextPool(nn.Module):
    """Fused context tokens (B, N, d) -> the red-teaming embedding: mean || max (B, 2d) for hybrid,
    flattened (B, N*d) for diffusion. No parameters: the checkpoint format is unchanged."""

    def __init__(self, hybrid: bool) -> None:
        super().__init__()
        self.hybrid = hybrid

    def forward(self, ctx: torch.Tensor) -> torch.Tensor:
        if self.hybrid:
            return torch.cat([ctx.mean(dim=1), ctx.amax(dim=1)], dim=-1)
        return ctx.flatten(1)


class PolicyNet(nn.Module):
    @classmethod
    def from_pretrained(cls, path, device: str = "cpu") -> "PolicyNet":
        """A checkpoint directory (``config.json`` + ``model.safetensors``) -> the model in eval mode;
        errors are PolicyError lines naming the file (checkpoint.load_model)."""
        from .checkpoint import load_model

        return load_model(path, device)[0]

    def __init__(self, cfg: PolicyNetConfig, norm: Normalization | None = None) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.image_encoders = nn.ModuleDict({c: ImageEncoder(d, cfg.tokens_per_camera) for c in cfg.cameras})
        self.instruction = KeypointPatchEncoder(d, cfg.patch_size, cfg.fourier_freqs)
        self.proprio = ProprioEncoder(cfg.proprio_dim, d, cfg.fourier_freqs)
        n = cfg.n_context_tokens + (1 if cfg.hybrid else 0)
        self.pos = nn.Parameter(torch.randn(1, n, d) * 0.02)  # token type / slot embedding
        if cfg.hybrid:
            self.readout = nn.Parameter(torch.randn(1, 1, d) * 0.02)
        layer = nn.TransformerEncoderLayer(d, cfg.heads, 2 * d, dropout=0.0, batch_first=True,
                                           norm_first=True, activation="gelu")
        self.fuser = nn.TransformerEncoder(layer, cfg.fuser_layers, enable_nested_tensor=False)
        self.fuser_norm = nn.LayerNorm(d)
        edm_kw = dict(sigma_data=cfg.sigma_data, sigma_min=cfg.sigma_min, sigma_max=cfg.sigma_max,
                      rho=cfg.rho, p_mean=cfg.p_mean, p_std=cfg.p_std)
        self.trajectory = EDM(Denoiser(cfg.action_dim, cfg.horizon, d, cfg.denoiser_layers, cfg.heads), **edm_kw)
        if cfg.hybrid:
            # the waypoint target is the pose plus the gripper command to apply on arrival
            self.waypoint = EDM(Denoiser(cfg.waypoint_dim + 1, 1, d, cfg.denoiser_layers, cfg.heads), **edm_kw)
            self.mode_head = nn.Sequential(nn.LayerNorm(d), nn.Linear(d, 1))
        self.pool = ContextPool(cfg.hybrid)
        self.set_normalization(norm or Normalization())

    # --- normalisation (kept in config.json, not in the weights) ----------------------------
    def set_normalization(self, norm: Normalization) -> None:
        self.norm = norm
        for name in ("action", "proprio", "waypoint"):
            mean = torch.tensor(getattr(norm, f"{name}_mean"), dtype=torch.float32)
            std = torch.tensor(getattr(norm, f"{name}_std"), dtype=torch.float32).clamp_min(1e-6)
            self.register_buffer(f"{name}_mean", mean, persistent=False)
            self.register_buffer(f"{name}_std", std, persistent=False)

    # --- context ---------------------------------------------------------------------------
    def fuse(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor | None]:
        """-> fused context tokens (B, N, d) and the readout token (B, 1, d) or None."""
        toks = [self.image_encoders[c](batch[c]) for c in self.cfg.cameras]  # each (B, S, d)
        toks.append(self.instruction(batch[self.cfg.instruction_camera], batch["keypoint"]))  # (B, 1, d)
        toks.append(self.proprio((batch["proprio"] - self.proprio_mean) / self.proprio_std))  # (B, 1, d)
        if self.cfg.hybrid:
            toks.append(self.readout.expand(toks[0].shape[0], 1, -1))
        h = self.fuser_norm(self.fuser(torch.cat(toks, dim=1) + self.pos))  # (B, N(+1), d)
        n = self.cfg.n_context_tokens
        return h[:, :n], (h[:, n:] if self.cfg.hybrid else None)

    def embedding(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The red-teaming embedding: hybrid (B, 2d) mean || max over the fused observation-instruction
        tokens; diffusion (B, N*d) all of them flattened."""
        ctx, _ = self.fuse(batch)
        return self.pool(ctx)

    # --- training --------------------------------------------------------------------------
    def loss(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        ctx, readout = self.fuse(batch)
        act = (batch["action"] - self.action_mean) / self.action_std  # (B, H, 5)
        out = {"trajectory": self.trajectory.loss(act, ctx)}
        if self.cfg.hybrid:
            wp = ((batch["waypoint"] - self.waypoint_mean) / self.waypoint_std)[:, None, :]  # (B, 1, 5)
            out["waypoint"] = self.waypoint.loss(wp, readout, batch.get("waypoint_valid"))
            logit = self.mode_head(readout[:, 0]).squeeze(-1)  # (B,)
            out["mode"] = F.binary_cross_entropy_with_logits(logit, batch["mode"].float())
        out["loss"] = sum(out.values())
        return out

    # --- inference -------------------------------------------------------------------------
    def sample_chunk(self, ctx: torch.Tensor, generator=None, steps: int | None = None) -> torch.Tensor:
        """Context tokens (B, N, d) -> raw action chunk (B, horizon, 5)."""
        x = self.trajectory.sample(ctx, (self.cfg.horizon, self.cfg.action_dim), steps or self.cfg.ode_steps, generator)
        return x * self.action_std + self.action_mean

    def sample_waypoint(self, readout: torch.Tensor, generator=None, steps: int | None = None) -> torch.Tensor:
        """Readout token (B, 1, d) -> raw [x, y, z, yaw, gripper] (B, 5)."""
        x = self.waypoint.sample(readout, (1, self.cfg.waypoint_dim + 1), steps or self.cfg.ode_steps, generator)[:, 0]
        return x * self.waypoint_std + self.waypoint_mean

    def p_dense(self, readout: torch.Tensor) -> torch.Tensor:
        """Readout token (B, 1, d) -> probability of the dense (near-object) mode (B,)."""
        return torch.sigmoid(self.mode_head(readout[:, 0]).squeeze(-1))

    @torch.no_grad()
    def act(self, batch: dict[str, torch.Tensor], generator: torch.Generator | None = None,
            steps: int | None = None) -> dict[str, torch.Tensor]:
        """-> chunk (B, horizon, 5) raw actions; hybrid adds waypoint (B, 5) and p_dense (B,)."""
        ctx, readout = self.fuse(batch)
        out = {"chunk": self.sample_chunk(ctx, generator, steps)}
        if self.cfg.hybrid:
            out["waypoint"] = self.sample_waypoint(readout, generator, steps)
            out["p_dense"] = self.p_dense(readout)
        return out
