"""The cell's two cameras: a fixed overhead camera and a wrist camera on the gripper.

Matrices follow pybullet's convention (flat, column-major OpenGL matrices); ``project`` maps a
world point to pixel coordinates (u = column, v = row, origin at the top-left corner).
"""
from __future__ import annotations

import numpy as np

CAMERAS = ("overhead", "wrist")

# Overhead camera: in front of the table (+x), above it, looking down at the mat; the table fills
# the lower part of the image, the robot and the room the upper part (as the paper's views).
OVERHEAD_EYE = (1.1, 0.0, 0.72)
OVERHEAD_TARGET = (0.5, 0.0, 0.0)
OVERHEAD_FOV = 55.0  # vertical field of view, degrees
# Wrist camera, in the gripper frame (z along the fingers, pointing down when the gripper does;
# x = the direction the fingers close along): beside the palm, looking past the fingertips.
WRIST_EYE = (0.0, 0.09, -0.02)
WRIST_TARGET = (0.0, -0.02, 0.35)
WRIST_UP = (0.0, 1.0, 0.0)
WRIST_FOV = 75.0
NEAR, FAR = 0.02, 5.0


def overhead_view(p) -> list[float]:
    return p.computeViewMatrix(OVERHEAD_EYE, OVERHEAD_TARGET, (0.0, 0.0, 1.0))


def wrist_view(p, frame_pos, frame_orn) -> list[float]:
    """View matrix of the wrist camera given the gripper frame's world pose."""
    rot = np.asarray(p.getMatrixFromQuaternion(frame_orn)).reshape(3, 3)  # gripper -> world
    pos = np.asarray(frame_pos)
    eye = pos + rot @ np.asarray(WRIST_EYE)
    target = pos + rot @ np.asarray(WRIST_TARGET)
    up = rot @ np.asarray(WRIST_UP)
    return p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())


def projection(p, fov: float) -> list[float]:
    return p.computeProjectionMatrixFOV(fov, 1.0, NEAR, FAR)


def project(point, view, proj, width: int, height: int) -> tuple[float, float]:
    """World point -> (u, v) pixel coordinates in an image rendered with ``view`` and ``proj``."""
    v = np.asarray(view, dtype=np.float64).reshape(4, 4).T  # column-major -> row-major
    pm = np.asarray(proj, dtype=np.float64).reshape(4, 4).T
    clip = pm @ v @ np.array([point[0], point[1], point[2], 1.0])
    ndc = clip[:3] / clip[3]
    u = (ndc[0] + 1.0) / 2.0 * width
    vv = (1.0 - ndc[1]) / 2.0 * height
    return float(u), float(vv)
