"""Architecture configuration of the two sample policies (paper appendix C, scaled to a 2-core CPU).

A :class:`PolicyNetConfig` is stored in every checkpoint's ``config.json`` beside the weights, together
with the checkpoint format version and the normalisation statistics; loading a checkpoint of
another version fails with :class:`PolicyError` naming the file and field.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping

from roboart.core.errors import RoboartError

FORMAT = "roboart.policy"
FORMAT_VERSION = 1
ARCHS = ("hybrid", "diffusion")
# upper bounds far beyond the sample policies: a config.json asking for more is corrupt or hostile,
# and is refused before a single tensor is allocated (d_model = 10**9 would ask for exabytes)
LIMITS = {"image_size": 4096, "d_model": 8192, "tokens_per_camera": 4096, "patch_size": 4096,
          "fourier_freqs": 64, "proprio_dim": 4096, "action_dim": 4096, "waypoint_dim": 4096, "horizon": 10000,
          "fuser_layers": 256, "denoiser_layers": 256, "heads": 256, "execute_steps": 10000, "ode_steps": 10000}
MAX_CAMERAS = 16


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
        self.cameras = tuple(self.cameras)
        for name, limit in LIMITS.items():
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v > limit:
                raise PolicyError(f"config field {name!r} must be an integer <= {limit}, got {v!r}")
        if not 1 <= len(self.cameras) <= MAX_CAMERAS or not all(isinstance(c, str) and c for c in self.cameras):
            raise PolicyError(f"config field 'cameras' must list 1 to {MAX_CAMERAS} camera names, got {self.cameras!r}")
        if self.arch not in ARCHS:
            raise PolicyError(f"config field 'arch': {self.arch!r} is not one of {', '.join(ARCHS)}")
        if self.instruction_camera not in self.cameras:
            raise PolicyError(f"config field 'instruction_camera': {self.instruction_camera!r} not in cameras")
        for name in ("image_size", "d_model", "tokens_per_camera", "patch_size", "horizon",
                     "fuser_layers", "denoiser_layers", "heads", "ode_steps", "execute_steps"):
            if int(getattr(self, name)) < 1:
                raise PolicyError(f"config field {name!r} must be >= 1, got {getattr(self, name)!r}")
        if int(self.fourier_freqs) < 0:
            raise PolicyError(f"config field 'fourier_freqs' must be >= 0, got {self.fourier_freqs}")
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
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise PolicyError(f"{where}: unknown field(s) {sorted(unknown)}")
        try:
            return cls(**dict(d))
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
        known = {f.name for f in fields(cls)}
        missing, unknown = known - set(d), set(d) - known
        if missing or unknown:
            raise PolicyError(f"{where}: missing {sorted(missing)} / unknown {sorted(unknown)} field(s)")
        try:
            return cls(**{k: [float(x) for x in v] for k, v in d.items()})
        except (TypeError, ValueError):
            raise PolicyError(f"{where}: every field must be a list of numbers") from None
