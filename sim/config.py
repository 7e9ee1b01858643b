"""Configuration of the robot cell: a validated dataclass whose errors name the field.

Geometry is in metres and radians, in the world frame: the robot base stands at the origin, the
table is in front of it along +x, z points up, the nominal table top is at z = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

from roboart.core.errors import RoboartError


# Workspace of the tool centre point (x, y ranges in metres; z is bounded by the mat and Z_MAX).
# The IIWA reaches all of it pointing down; the mat's object area must lie inside it.
X_RANGE, Y_RANGE, Z_MAX = (0.3, 0.8), (-0.3, 0.3), 0.35


class SimError(RoboartError, ValueError):
    """A user-caused error in the sim cell (bad config, factor, placement, policy)."""


@dataclass
class CellConfig:
    """Everything about the cell that is not a factor (factors come from the realisation file)."""

    # Camera resolution (square images for both cameras). 96 keeps rendering ~10 ms per frame on
    # one CPU core (TinyRenderer), so a rollout renders both cameras every step at >= 60 episodes/min.
    resolution: int = 96
    # Shadows make the light direction visible but roughly double the render time per frame.
    shadows: bool = False
    # 10 Hz control; physics runs at 240 Hz, 24 sub-steps per control step.
    control_hz: float = 10.0
    physics_hz: float = 240.0
    # Per-step action limits (|dx|, |dy|, |dz| in metres; |dyaw| in radians): 0.4 m/s, 2.5 rad/s.
    max_translation: float = 0.04
    max_rotation: float = 0.25
    # Gripper state moves by at most this much per step (1 = open, 0 = closed): closing takes 2 steps.
    gripper_speed: float = 0.5
    # Attach-on-close grasp tolerances: the tool centre point must be this close to the target's
    # grasp point (horizontal distance, vertical distance) and the yaw aligned with one of the
    # object's grasp directions (objects with rotational symmetry ignore yaw).
    grasp_xy_tolerance: float = 0.015
    grasp_z_tolerance: float = 0.02
    grasp_yaw_tolerance_deg: float = 30.0
    # Success: the target lifted >= 5 cm above its resting height and held (attached)
    # for this many consecutive control steps.
    success_lift: float = 0.05
    success_hold_steps: int = 2
    # Episode caps: the paper caps at 30 policy queries; env steps are capped too so that a policy
    # returning long chunks cannot run forever (15 s at 10 Hz).
    max_queries: int = 30
    max_steps: int = 150
    # A waypoint query is executed by the IK planner for at most this many steps, then re-queried.
    waypoint_max_steps: int = 15
    # Tool centre point (TCP) in the gripper frame: this far below the IIWA flange (link 6) and this
    # far beside its axis (perpendicular to the closing direction). The defaults (0.24, 0) are the
    # flange axis, which the collected demonstrations use; (0.26, 0.024) centres the TCP between the
    # finger pads, just above the fingertips (a more faithful grasp picture; changes the data).
    tcp_offset: float = 0.24
    tcp_lateral: float = 0.0
    # Start pose of the tool centre point [x, y, z, yaw] (above the near edge of the mat).
    start_pose: tuple[float, float, float, float] = (0.45, 0.0, 0.30, 0.0)

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> SimError:
            return SimError(f"CellConfig: field {name!r} {why}")

        if not isinstance(self.resolution, int) or not 16 <= self.resolution <= 1024:
            raise bad("resolution", f"must be an integer in [16, 1024], got {self.resolution!r}")
        for name in ("control_hz", "physics_hz", "max_translation", "max_rotation", "gripper_speed",
                     "grasp_xy_tolerance", "grasp_z_tolerance", "grasp_yaw_tolerance_deg", "success_lift"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise bad(name, f"must be a positive number, got {v!r}")
        if self.physics_hz < self.control_hz:
            raise bad("physics_hz", "must be >= control_hz")
        if not isinstance(self.tcp_offset, (int, float)) or not 0.15 <= self.tcp_offset <= 0.35:
            raise bad("tcp_offset", f"must be a number in [0.15, 0.35] metres, got {self.tcp_offset!r}")
        if not isinstance(self.tcp_lateral, (int, float)) or not -0.05 <= self.tcp_lateral <= 0.05:
            raise bad("tcp_lateral", f"must be a number in [-0.05, 0.05] metres, got {self.tcp_lateral!r}")
        for name in ("success_hold_steps", "max_queries", "max_steps", "waypoint_max_steps"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise bad(name, f"must be a positive integer, got {v!r}")
        if len(self.start_pose) != 4:
            raise bad("start_pose", "must be [x, y, z, yaw]")
        self.start_pose = tuple(float(v) for v in self.start_pose)  # type: ignore[assignment]

    @property
    def substeps(self) -> int:
        return max(1, int(round(self.physics_hz / self.control_hz)))

    def to_json(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}
