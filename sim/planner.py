"""The cell's waypoint planner: straight-line end-effector motion to a pose, within the action limits.

A waypoint ``[x, y, z, yaw]`` plus a gripper command is reached by a sequence of 10 Hz actions
(the same ``[dx, dy, dz, dyaw, grip]`` actions a policy emits): each step moves along the straight
line to the pose, scaled so that no component exceeds its limit; the gripper command is applied
once the pose is reached (the gripper keeps its previous command while moving).
"""
from __future__ import annotations

import math

import numpy as np

POS_TOL = 1e-3  # metres: a waypoint is reached within 1 mm ...
YAW_TOL = 0.01  # ... and 0.01 rad


def yaw_delta(target: float, current: float) -> float:
    return (target - current + math.pi) % (2 * math.pi) - math.pi


def waypoint_action(cell, pose, gripper: float) -> np.ndarray:
    """The next action towards ``pose`` (4,) with gripper command ``gripper`` (1 open, 0 close)."""
    c = cell.config
    pose = np.asarray(pose, dtype=np.float64)
    d = np.empty(4)
    d[:3] = pose[:3] - cell.pose[:3]
    d[3] = yaw_delta(pose[3], cell.pose[3])
    limits = np.array([c.max_translation] * 3 + [c.max_rotation])
    scale = max(1.0, float(np.max(np.abs(d) / limits)))
    d = d / scale
    arrived = scale == 1.0
    grip = (1.0 if gripper >= 0.5 else 0.0) if arrived else cell.gripper_cmd
    return np.array([*d, grip], dtype=np.float32)


def reached(cell, pose, gripper: float) -> bool:
    pose = np.asarray(pose, dtype=np.float64)
    g = 1.0 if gripper >= 0.5 else 0.0
    return (float(np.max(np.abs(pose[:3] - cell.pose[:3]))) <= POS_TOL
            and abs(yaw_delta(pose[3], cell.pose[3])) <= YAW_TOL and cell.gripper == g)
