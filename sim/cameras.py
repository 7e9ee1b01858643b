"""The cell's two cameras: a fixed overhead camera and a wrist camera on the gripper.

Matrices follow pybullet's convention (flat, column-major OpenGL matrices); ``project`` maps a
world point to pixel coordinates (u = column, v = row, origin at the top-left corner).

A factor's ``camera`` effects (``sim/factors.py`` ``CameraEffects``) move a camera (pose offsets,
field-of-view scale) and change how its image forms: ``apply_effects`` applies them to a rendered
image as a physical camera would (a smudge on the lens, defocus, exposure gain, sensor noise).
"""
from __future__ import annotations

import math

import numpy as np

from .realisation import NO_CAMERA_EFFECTS, CameraEffects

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


def overhead_view(p, effects: CameraEffects = NO_CAMERA_EFFECTS) -> list[float]:
    """View matrix of the overhead camera, moved by ``effects`` offsets (world frame, metres)."""
    if not effects.moved:
        return p.computeViewMatrix(OVERHEAD_EYE, OVERHEAD_TARGET, (0.0, 0.0, 1.0))
    eye = np.add(OVERHEAD_EYE, effects.eye_offset)
    target = np.add(OVERHEAD_TARGET, effects.target_offset)
    return p.computeViewMatrix(eye.tolist(), target.tolist(), (0.0, 0.0, 1.0))


def wrist_view(p, frame_pos, frame_orn, effects: CameraEffects = NO_CAMERA_EFFECTS) -> list[float]:
    """View matrix of the wrist camera given the gripper frame's world pose (offsets in that frame)."""
    rot = np.asarray(p.getMatrixFromQuaternion(frame_orn)).reshape(3, 3)  # gripper -> world
    pos = np.asarray(frame_pos)
    eye = pos + rot @ np.add(WRIST_EYE, effects.eye_offset)
    target = pos + rot @ np.add(WRIST_TARGET, effects.target_offset)
    up = rot @ np.asarray(WRIST_UP)
    return p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())


def projection(p, fov: float, effects: CameraEffects = NO_CAMERA_EFFECTS) -> list[float]:
    return p.computeProjectionMatrixFOV(fov * effects.fov_scale if effects.moved else fov, 1.0, NEAR, FAR)


def project(point, view, proj, width: int, height: int) -> tuple[float, float]:
    """World point -> (u, v) pixel coordinates in an image rendered with ``view`` and ``proj``."""
    v = np.asarray(view, dtype=np.float64).reshape(4, 4).T  # column-major -> row-major
    pm = np.asarray(proj, dtype=np.float64).reshape(4, 4).T
    clip = pm @ v @ np.array([point[0], point[1], point[2], 1.0])
    ndc = clip[:3] / clip[3]
    u = (ndc[0] + 1.0) / 2.0 * width
    vv = (1.0 - ndc[1]) / 2.0 * height
    return float(u), float(vv)


# --- image formation -------------------------------------------------------------------------------
SMUDGE_COLOR = np.array([22.0, 19.0, 16.0])  # a dark, slightly brown smudge (dirt on the lens)


def occlusion_mask(height: int, width: int, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """(H, W) opacity in [0, 1] of a dark blob from a random corner: a wobbly quarter disc whose
    opaque part (opacity >= 0.5) covers ``fraction`` of the image, with a soft (out-of-focus) rim."""
    corner = int(rng.integers(4))
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
    if corner & 1:
        cols = width - cols
    if corner & 2:
        rows = height - rows
    dist = np.hypot(rows, cols)
    angle = np.arctan2(rows, cols)
    phase = rng.uniform(0, 2 * math.pi, 3)
    wobble = 1.0 + 0.08 * sum(np.sin((k + 2) * 2 * angle + phase[k]) for k in range(3)) / 3
    rel = dist / wobble  # radius of the blob boundary through each pixel
    radius = float(np.quantile(rel, fraction))  # exactly ``fraction`` of the pixels lie inside
    soft = max(1.0, 0.04 * max(height, width))
    return np.clip(0.5 + (radius - rel) / (2 * soft), 0.0, 1.0)


def gaussian_blur(img: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur (sigma in pixels, 3 sigma support) of a float (H, W, C) image, edges extended."""
    from scipy.ndimage import gaussian_filter  # imported only where a factor blurs

    return gaussian_filter(img, sigma=(sigma, sigma, 0), mode="nearest", truncate=3.0)


def apply_effects(img: np.ndarray, effects: CameraEffects, seed: int, step: int, camera: str) -> np.ndarray:
    """A rendered uint8 (H, W, 3) image as the changed camera forms it: the smudge on the lens
    (occlusion, placed per episode: seeded from (seed, camera)), defocus (blur), exposure gain,
    sensor noise (seeded from (seed, step, camera)), then clipping to uint8. No effects: ``img``."""
    if not effects.image_effects:
        return img
    cam = CAMERAS.index(camera)
    out = img.astype(np.float64)
    if effects.occlusion > 0:
        alpha = occlusion_mask(*img.shape[:2], effects.occlusion, np.random.default_rng([int(seed), cam, 11]))
        out = out * (1 - alpha[..., None]) + SMUDGE_COLOR * alpha[..., None]
    if effects.blur > 0:
        out = gaussian_blur(out, effects.blur)
    out = out * effects.exposure
    if effects.noise > 0:
        out = out + np.random.default_rng([int(seed), int(step), cam, 12]).normal(0.0, effects.noise, out.shape)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
