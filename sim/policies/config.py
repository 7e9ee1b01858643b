"""Architecture configuration of the two sample policies (paper appendix C, scaled to a 2-core CPU).

A :class:`PolicyNetConfig` is stored in every checkpoint's ``config.json`` beside the weights, together
with the checkpoint format version and the normalisation statistics; loading a checkpoint of
another version fails with :class:`PolicyError` naming the file and field.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping

from roboart.core import schema
from roboart.core.errors import RoboartError
from roboart.core.schema import sim as ss

FORMAT = "roboart.policy"
FORMAT_VERSION = 1
ARCHS = ("hybrid", "diffusion")
# the bounds of every field (far beyond the sample policies: a config.json asking for more is corrupt
# or hostile, and is refused before a single tensor is allocated) are declared in core/schema/sim.py
MAX_CAMERAS = ss.MAX_CAMERAS


class PolicyError(RoboartError, ValueError):
    """A bad policy checkpoint, config or training request; the message names the file/field."""


@dataclass
class PolicyNetConfig:
    """Network hyper-parameters of a :class:`PolicyNet`; every default says where it comes from."""

    arch: str = "hybrid"  # "hybrid" (pi_hyb) or "diffusion" (pi_dfn), appendix C
    image_size: int = 96  # the sim cell's default camera resolution (H = W)
    cameras: tuple[str, ...] = ("overhead", "wrist")  # one encoder per camera (appendix C)
    instruction_camera: str = "overhead"  # the keypoint lives in the overhead image
    d_model: int = 64  # paper uses ViT widths; 64 keeps CPU training on 2 shared cores to minutes
    tokens_per_camera: int = 8  # TokenLearner output; paper 128 per image at ViT resolution
    patch_size: int = 32  # keypoint patch; paper 64x64 at a larger resolution, scaled to 96x96
    fourier_freqs: int = 6  # sin/cos frequencies added to the keypoint and proprio tokens (0 = off)
    proprio_dim: int = 5  # [x, y, z, yaw, gripper]
    action_dim: int = 5  # [dx, dy, dz, dyaw, grip]
    waypoint_dim: int = 4  # [x, y, z, yaw] end-effector target pose (+ 1 gripper command, predicted with it)
    horizon: int = 10  # action horizon, paper table 3 (1 s at 10 Hz, executed open loop)
    fuser_layers: int = 2  # context fuser depth (self-attention)
    denoiser_layers: int = 2  # diffusion transformer decoder depth (self + cross attention)
    heads: int = 4
    execute_steps: int = 10  # actions of each chunk executed open loop before re-querying (paper: all 10)
    ode_steps: int = 10  # Heun steps at inference (19 network calls); paper uses 30, CPU budget
    sigma_data: float = 1.0  # actions are standardised to unit variance
    sigma_min: float = 0.002  # Karras et al. 2022 (EDM) defaults
    sigma_max: float = 80.0
    rho: float = 7.0
    p_mean: float = -1.2  # log-normal training sigma distribution (EDM)
    p_std: float = 1.2

    def __post_init__(self) -> None:
        values = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}
        schema.decode(values, ss.PolicyNet, PolicyError, "config field")  # types and bounds
        self.cameras = tuple(self.cameras)
        if self.arch not in ARCHS:
            raise PolicyError(f"config field 'arch': {self.arch!r} is not one of {', '.join(ARCHS)}")
        if self.instruction_camera not in self.cameras:
            raise PolicyError(f"config field 'instruction_camera': {self.instruction_camera!r} not in cameras")
        if self.execute_steps > self.horizon:
            raise PolicyError(f"config field 'execute_steps' ({self.execute_steps}) exceeds 'horizon' ({self.horizon})")
        if self.d_model % self.heads:
            raise PolicyError(f"config field 'heads': d_model {self.d_model} is not divisible by {self.heads}")
        if self.patch_size % 8:
            raise PolicyError(f"config field 'patch_size' must be a multiple of 8, got {self.patch_size}")

    @property
    def hybrid(self) -> bool:
        return self.arch == "hybrid"

    @property
    def n_context_tokens(self) -> int:
        """Observation-instruction tokens: per-camera tokens + 1 instruction + 1 proprio token."""
        return len(self.cameras) * self.tokens_per_camera + 2

    @property
    def embedding_dim(self) -> int:
        """Red-teaming embedding size: hybrid = mean and max over the fused observation-instruction
        tokens, concatenated (2 * d_model = 128); diffusion = all context tokens flattened
        (n_context_tokens * d_model = 18 * 64 = 1152)."""
        return 2 * self.d_model if self.hybrid else self.n_context_tokens * self.d_model

    def token_groups(self) -> dict[str, slice]:
        """The embedding columns of each group of context tokens, for the diffusion architecture
        (its embedding is the tokens flattened in order: ``tokens_per_camera`` per camera, then the
        instruction token, then the proprio token): ``all``, one per camera, ``cameras`` and
        ``instruction+proprio``. Empty for the hybrid architecture (it pools every token)."""
        if self.hybrid:
            return {}
        d, t, n = self.d_model, self.tokens_per_camera, len(self.cameras)
        groups = {"all": slice(0, (n * t + 2) * d)}
        for i, c in enumerate(self.cameras):
            groups[c] = slice(i * t * d, (i + 1) * t * d)
        groups["cameras"] = slice(0, n * t * d)
        groups["instruction+proprio"] = slice(n * t * d, (n * t + 2) * d)
        return groups

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["cameras"] = list(self.cameras)
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str = "config") -> "PolicyNetConfig":
        table = schema.decode(d, ss.PolicyNet, PolicyError, "field", where)  # unknown fields, types, bounds
        try:
            return cls(**schema.given(table))
        except PolicyError as exc:
            raise PolicyError(f"{where}: {exc}") from None


@dataclass
class Normalization:
    """Per-dimension mean/std of actions, proprio and waypoints (from the training demos)."""

    action_mean: list[float] = field(default_factory=lambda: [0.0] * 5)
    action_std: list[float] = field(default_factory=lambda: [1.0] * 5)
    proprio_mean: list[float] = field(default_factory=lambda: [0.0] * 5)
    proprio_std: list[float] = field(default_factory=lambda: [1.0] * 5)
    waypoint_mean: list[float] = field(default_factory=lambda: [0.0] * 5)  # pose (4) + gripper command
    waypoint_std: list[float] = field(default_factory=lambda: [1.0] * 5)

    def to_json(self) -> dict[str, list[float]]:
        return {k: [float(x) for x in v] for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, d: Mapping[str, Any], where: str = "normalization") -> "Normalization":
        table = schema.decode(d, ss.Normalization, PolicyError, "field", where)  # every field, finite numbers
        return cls(**{k: [float(x) for x in v] for k, v in schema.given(table).items()})
