"""The robot cell: a Kuka IIWA with a parallel gripper at a table with a pink mat, in PyBullet.

``Cell(config, realisations)`` owns one headless (DIRECT) pybullet client. ``reset(factor, seed)``
rebuilds the whole world (``resetSimulation``: every episode starts from the same engine state, so
an episode is a pure function of factor, seed and actions), samples the nominal layout from the
seed only (objects, poses, target: the same under every factor, a matched-seed control), then
applies the factor's realisation (light, mat/table/floor colour or texture, table height,
distractors, camera pose and image formation). The poses come from ``sim/placement.py`` (pure
sampling), the bodies from ``sim/bodies.py``, the camera effects from ``sim/cameras.py``.

Control: ``step(action)`` with ``action = [dx, dy, dz, dyaw, grip]`` (clipped end-effector deltas
of the tool centre point, gripper command 1 open / 0 close). The arm is driven kinematically
(exact IK, joints set each control step) and does not collide with the objects; the objects are
dynamic. The grasp is attach-on-close: when the gripper finishes closing, the target (or any
object) is attached only if the tool centre point is within the configured tolerances of the
object's grasp point; otherwise the gripper closes on nothing.
"""
from __future__ import annotations

import contextlib
import math
import os
import sys
from pathlib import Path

import numpy as np

from roboart.core.observations import Instruction, Observation
from roboart.core.registry import require_package

from . import cameras
from .bodies import make_body, textured_box
from .config import X_RANGE, Y_RANGE, Z_MAX, CellConfig, SimError
from .factors import load_realisations
from .realisation import NOMINAL, Realisation, RealisationLibrary
from .placement import MAT_THICKNESS, PlacedObject, place_distractors, sample_layout

EE_LINK, GRIPPER_LINK = 6, 7
ARM_JOINTS = tuple(range(7))
IK_TOLERANCE = 5e-4  # metres
FINGER_OPEN = 0.3  # finger joint angle when fully open (kuka_with_gripper2)
REST_POSE = (0.0, 0.45, 0.0, -1.55, 0.0, 1.15, 0.0)
Z_ABOVE_SURFACE = 0.015  # lowest TCP height above the mat (the fingertips reach 1.5 cm below the TCP)
YAW_RANGE = (-math.pi, math.pi)


@contextlib.contextmanager
def _quiet_stdout():
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError):  # no real stdout (e.g. captured): nothing to silence
        yield
        return
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)
        os.close(devnull)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


class Cell:
    """One pybullet world (see the module docstring). Not thread-safe; one per process."""

    def __init__(self, config: CellConfig | None = None,
                 realisations: RealisationLibrary | str | Path | None = None) -> None:
        self.config = config or CellConfig()
        self.lib = realisations if isinstance(realisations, RealisationLibrary) else load_realisations(realisations)
        pybullet = require_package("pybullet", "sim")
        require_package("pybullet_data", "sim", "pybullet")
        from pybullet_utils import bullet_client

        with _quiet_stdout():  # pybullet prints "argv[0]=" on the C-level stdout when connecting
            self.p = bullet_client.BulletClient(connection_mode=pybullet.DIRECT)
        self._pb = pybullet
        self.factor: str = NOMINAL
        self.seed: int = 0
        self.steps = 0
        self._res = self.config.resolution
        self._proj = {"overhead": cameras.projection(self.p, cameras.OVERHEAD_FOV),
                      "wrist": cameras.projection(self.p, cameras.WRIST_FOV)}
        self._overhead_view = cameras.overhead_view(self.p)

    # --- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        try:
            self.p.disconnect()
        except Exception:  # already disconnected
            pass

    def __enter__(self) -> "Cell":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def reset(self, factor: str, seed: int, render: bool = True) -> Observation | None:
        """Build the scene of (factor, seed) and return the first observation."""
        real = self.lib[factor]
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise SimError(f"seed must be a non-negative integer, got {seed!r}")
        self.factor, self.seed, self.real = factor, int(seed), real
        self.layout = sample_layout(self.lib, seed)
        self.distractors = place_distractors(self.lib, real, self.layout, seed)
        p = self.p
        p.resetSimulation()
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.config.physics_hz, numSolverIterations=30,
                                    deterministicOverlappingPairs=1)
        self.surface_z = real.table_height_offset + MAT_THICKNESS
        self._camera_effects = {cam: real.camera(cam) for cam in cameras.CAMERAS}
        self._proj = {cam: cameras.projection(p, fov, self._camera_effects[cam])
                      for cam, fov in (("overhead", cameras.OVERHEAD_FOV), ("wrist", cameras.WRIST_FOV))}
        self._overhead_view = cameras.overhead_view(p, self._camera_effects["overhead"])
        self._build_static(real)
        self._build_robot()
        for obj in self.layout.objects:
            obj.body = make_body(p, obj.spec.parts, (obj.x, obj.y, self.surface_z), obj.yaw, obj.spec.mass)
            p.changeDynamics(obj.body, -1, lateralFriction=0.8, rollingFriction=0.002, spinningFriction=0.002)
            for link in range(-1, p.getNumJoints(self.robot)):
                p.setCollisionFilterPair(self.robot, obj.body, link, -1, 0)
        self.distractor_bodies = [make_body(p, d.spec.parts, (d.x, d.y, d.z), d.yaw, 0.0)
                                  for d in self.distractors]
        for _ in range(10):  # settle contacts
            p.stepSimulation()
        for obj in self.layout.objects:
            obj.rest_z = p.getBasePositionAndOrientation(obj.body)[0][2]
        self.steps = 0
        self.attached: PlacedObject | None = None
        self._attach_rel = None
        self._hold = 0
        self.success = False
        self.last_grasp_error: dict | None = None
        x, y, z, yaw = self.config.start_pose
        self.pose = np.array([x, y, z, yaw], dtype=np.float64)  # commanded TCP pose
        self.gripper = 1.0
        self.gripper_cmd = 1.0
        self._apply_arm()
        tgt = self.layout.target_object
        centre = (tgt.x, tgt.y, tgt.rest_z + tgt.spec.height / 2)
        self.keypoint = cameras.project(centre, self._overhead_view, self._proj["overhead"], self._res, self._res)
        return self.observe() if render else None

    # --- building -----------------------------------------------------------------------------
    def _build_static(self, real: Realisation) -> None:
        p, sc = self.p, self.lib.scene
        off = real.table_height_offset
        floor_z = -sc.table_height
        self.floor = textured_box(p, [3, 3, 0.01], [0.5, 0, floor_z - 0.01], real.floor)
        th = (sc.table_height + off) / 2
        self.table = textured_box(p, [sc.table_size[0] / 2, sc.table_size[1] / 2, th],
                                  [sc.mat_center[0], sc.mat_center[1], off - th], real.table)
        self.mat = textured_box(p, [sc.mat_size[0] / 2, sc.mat_size[1] / 2, MAT_THICKNESS / 2],
                                [sc.mat_center[0], sc.mat_center[1], off + MAT_THICKNESS / 2], real.mat)
        # pedestal of the robot, from the floor to its base
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=0.1, length=sc.table_height, rgbaColor=[0.3, 0.3, 0.32, 1])
        p.createMultiBody(0, -1, vis, [0, 0, floor_z + sc.table_height / 2])

    def _build_robot(self) -> None:
        import pybullet_data

        p = self.p
        p.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.robot = p.loadSDF("kuka_iiwa/kuka_with_gripper2.sdf")[0]
        p.resetBasePositionAndOrientation(self.robot, [0, 0, 0], [0, 0, 0, 1])
        n = p.getNumJoints(self.robot)
        info = [p.getJointInfo(self.robot, j) for j in ARM_JOINTS]
        self._ll = [i[8] for i in info]
        self._ul = [i[9] for i in info]
        self._jr = [u - l for l, u in zip(self._ll, self._ul)]
        for j in range(n):
            p.resetJointState(self.robot, j, REST_POSE[j] if j < 7 else 0.0)
            p.setJointMotorControl2(self.robot, j, p.VELOCITY_CONTROL, force=0)
        self._down = p.getQuaternionFromEuler([0, -math.pi, 0])
        # the robot is kinematic: no gravity effects, no collisions with its own table
        for j in range(-1, n):
            p.changeDynamics(self.robot, j, mass=0)

    # --- kinematics ---------------------------------------------------------------------------
    def _apply_arm(self) -> None:
        p = self.p
        x, y, z, yaw = self.pose
        flange = np.array([x, y, z + self.config.tcp_offset]) - self._lateral(yaw)
        best = None
        for start in (None, REST_POSE):  # from the current configuration; if stuck, from the rest pose
            if start is not None:
                for j in ARM_JOINTS:
                    p.resetJointState(self.robot, j, start[j])
            for _ in range(3):
                q = p.calculateInverseKinematics(self.robot, EE_LINK, flange.tolist(), self._down,
                                                 lowerLimits=self._ll, upperLimits=self._ul, jointRanges=self._jr,
                                                 restPoses=list(REST_POSE), maxNumIterations=50,
                                                 residualThreshold=1e-5)
                for j in ARM_JOINTS:
                    p.resetJointState(self.robot, j, q[j])
                err = float(np.linalg.norm(np.asarray(
                    p.getLinkState(self.robot, EE_LINK, computeForwardKinematics=True)[4]) - flange))
                if best is None or err < best[0]:
                    best = (err, q[:7])
                if err < IK_TOLERANCE:
                    break
            if best[0] < IK_TOLERANCE:
                break
        for j in ARM_JOINTS:
            p.resetJointState(self.robot, j, best[1][j])
        p.resetJointState(self.robot, GRIPPER_LINK, self._yaw_joint(yaw))
        a = FINGER_OPEN * self.gripper
        p.resetJointState(self.robot, 8, -a)
        p.resetJointState(self.robot, 11, a)

    def _lateral(self, yaw: float) -> np.ndarray:
        """World offset of the TCP from the flange axis (``tcp_lateral`` along the gripper's y)."""
        d = self.config.tcp_lateral
        return np.array([-d * math.sin(yaw), d * math.cos(yaw), 0.0])

    def _yaw_joint(self, yaw: float) -> float:
        # with link 6 pointing down (euler [0, -pi, 0]), a rotation of the gripper joint by +a turns
        # the gripper by -a about the world z axis
        return -yaw

    def tcp_pose(self) -> np.ndarray:
        """Measured tool centre point [x, y, z, yaw] (forward kinematics)."""
        p = self.p
        ls = p.getLinkState(self.robot, GRIPPER_LINK, computeForwardKinematics=True)
        orn = ls[5]
        rot = np.asarray(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        flange = np.asarray(p.getLinkState(self.robot, EE_LINK, computeForwardKinematics=True)[4])
        finger_axis = rot @ np.array([-1.0, 0.0, 0.0])  # world yaw = commanded yaw
        yaw = math.atan2(finger_axis[1], finger_axis[0])
        tcp = flange + rot @ np.array([0.0, 0.0, self.config.tcp_offset]) + self._lateral(yaw)
        return np.array([tcp[0], tcp[1], tcp[2], yaw])

    # --- control ------------------------------------------------------------------------------
    def clip_action(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (5,) or not np.all(np.isfinite(a)):
            raise SimError(f"action must be 5 finite numbers [dx, dy, dz, dyaw, grip], got {np.asarray(action).tolist()}")
        c = self.config
        out = a.copy()
        out[:3] = np.clip(a[:3], -c.max_translation, c.max_translation)
        out[3] = np.clip(a[3], -c.max_rotation, c.max_rotation)
        out[4] = 1.0 if a[4] >= 0.5 else 0.0
        return out

    def step(self, action, render: bool = True) -> Observation | None:
        """Apply one 10 Hz action; returns the next observation (None with ``render=False``)."""
        a = self.clip_action(action)
        c = self.config
        pose = self.pose + a[:4]
        pose[0] = np.clip(pose[0], *X_RANGE)
        pose[1] = np.clip(pose[1], *Y_RANGE)
        pose[2] = np.clip(pose[2], self.surface_z + Z_ABOVE_SURFACE, Z_MAX)
        pose[3] = np.clip(pose[3], *YAW_RANGE)
        self.pose = pose
        self.gripper_cmd = a[4]
        was = self.gripper
        self.gripper = float(np.clip(self.gripper_cmd, was - c.gripper_speed, was + c.gripper_speed))
        self._apply_arm()
        if self.attached is not None and self.gripper > 0.5:
            self.attached, self._attach_rel = None, None
        if self.attached is None and self.gripper == 0.0 and was > 0.0:
            self._try_attach()
        p = self.p
        for _ in range(c.substeps):
            if self.attached is not None:
                self._carry()
            p.stepSimulation()
        if self.attached is not None:
            self._carry()
        self.steps += 1
        tgt = self.layout.target_object
        lifted = p.getBasePositionAndOrientation(tgt.body)[0][2] - tgt.rest_z
        self._hold = self._hold + 1 if (self.attached is tgt and lifted >= c.success_lift) else 0
        if self._hold >= c.success_hold_steps:
            self.success = True
        return self.observe() if render else None

    def grasp_point(self, obj: PlacedObject) -> np.ndarray:
        """World grasp point of an object (its axis, at the object's grasp height)."""
        pos, _ = self.p.getBasePositionAndOrientation(obj.body)
        return np.array([pos[0], pos[1], pos[2] + obj.spec.grasp_z])

    def object_yaw(self, obj: PlacedObject) -> float:
        _, orn = self.p.getBasePositionAndOrientation(obj.body)
        return float(self.p.getEulerFromQuaternion(orn)[2])

    def grasp_yaw_error(self, obj: PlacedObject, yaw: float) -> float:
        sym = obj.spec.symmetry_deg
        if sym <= 0:
            return 0.0
        period = math.radians(sym)
        d = (yaw - self.object_yaw(obj)) % period
        return min(d, period - d)

    def _try_attach(self) -> None:
        c = self.config
        tcp = self.tcp_pose()
        best = None
        for obj in self.layout.objects:
            g = self.grasp_point(obj)
            dxy = math.hypot(tcp[0] - g[0], tcp[1] - g[1])
            dz = abs(tcp[2] - max(g[2], self.surface_z + Z_ABOVE_SURFACE))
            dyaw = self.grasp_yaw_error(obj, tcp[3])
            err = {"object": obj.spec.name, "xy": dxy, "z": dz, "yaw_deg": math.degrees(dyaw)}
            if best is None or dxy < best["xy"]:
                best = err
            if dxy <= c.grasp_xy_tolerance and dz <= c.grasp_z_tolerance and \
                    math.degrees(dyaw) <= c.grasp_yaw_tolerance_deg:
                self.attached = obj
                inv_pos, inv_orn = self.p.invertTransform(*self._gripper_frame())
                opos, oorn = self.p.getBasePositionAndOrientation(obj.body)
                self._attach_rel = self.p.multiplyTransforms(inv_pos, inv_orn, opos, oorn)
                self.last_grasp_error = err
                return
        self.last_grasp_error = best

    def _gripper_frame(self):
        ls = self.p.getLinkState(self.robot, GRIPPER_LINK, computeForwardKinematics=True)
        return ls[4], ls[5]

    def _carry(self) -> None:
        pos, orn = self.p.multiplyTransforms(*self._gripper_frame(), *self._attach_rel)
        self.p.resetBasePositionAndOrientation(self.attached.body, pos, orn)
        self.p.resetBaseVelocity(self.attached.body, [0, 0, 0], [0, 0, 0])

    # --- observation --------------------------------------------------------------------------
    def view_matrix(self, camera: str) -> list[float]:
        if camera == "overhead":
            return self._overhead_view
        if camera == "wrist":
            return cameras.wrist_view(self.p, *self._gripper_frame(), self._camera_effects["wrist"])
        raise SimError(f"unknown camera {camera!r}; the cell has {', '.join(cameras.CAMERAS)}")

    def _camera_image(self, camera: str, segmentation: bool):
        p = self.p
        light = self.real.light
        res = self._res
        return p.getCameraImage(res, res, self.view_matrix(camera), self._proj[camera],
                                lightDirection=list(light.direction), lightColor=list(light.color),
                                lightDistance=3.0, shadow=int(self.config.shadows),
                                lightAmbientCoeff=light.ambient, lightDiffuseCoeff=light.diffuse,
                                lightSpecularCoeff=light.specular, renderer=p.ER_TINY_RENDERER,
                                flags=0 if segmentation else p.ER_NO_SEGMENTATION_MASK)

    def render(self, camera: str) -> np.ndarray:
        """RGB uint8 (H, W, 3) image of one camera under the factor's light, formed by the factor's
        camera effects (blur, exposure, noise seeded by (seed, step, camera), occlusion)."""
        res = self._res
        rgba = np.asarray(self._camera_image(camera, False)[2], dtype=np.uint8).reshape(res, res, 4)
        img = np.ascontiguousarray(rgba[:, :, :3])
        return cameras.apply_effects(img, self._camera_effects[camera], self.seed, self.steps, camera)

    def segmentation(self, camera: str) -> np.ndarray:
        """(H, W) int32 body id seen at each pixel (-1: nothing); ids in ``self.bodies``."""
        res = self._res
        seg = np.asarray(self._camera_image(camera, True)[4], dtype=np.int64).reshape(res, res)
        return np.where(seg < 0, -1, seg & ((1 << 24) - 1)).astype(np.int32)

    def proprio(self) -> np.ndarray:
        """float32 [x, y, z, yaw, gripper] of the tool centre point (gripper 1 open, 0 closed)."""
        x, y, z, yaw = self.tcp_pose()
        return np.array([x, y, z, yaw, self.gripper], dtype=np.float32)

    @property
    def episode_id(self) -> str:
        return f"{self.factor}-s{self.seed:06d}"

    def observe(self) -> Observation:
        return Observation(
            self.episode_id, self.steps,
            {cam: self.render(cam) for cam in cameras.CAMERAS},
            self.proprio(),
            Instruction(camera="overhead", keypoint=(round(self.keypoint[0], 3), round(self.keypoint[1], 3)), text=None),
            {"factor": self.factor, "seed": self.seed, "target": self.layout.target_object.spec.name,
             "objects": [o.spec.name for o in self.layout.objects], "source": "roboart.sim"})

    # --- privileged state (the demonstrator's) ------------------------------------------------
    def target_grasp_pose(self) -> np.ndarray:
        """[x, y, z, yaw] of a grasp of the target: its grasp point, yaw nearest the current one."""
        tgt = self.layout.target_object
        g = self.grasp_point(tgt)
        z = max(g[2], self.surface_z + Z_ABOVE_SURFACE)
        yaw = self.pose[3]
        sym = tgt.spec.symmetry_deg
        if sym > 0:
            period = math.radians(sym)
            base = self.object_yaw(tgt)
            k = round((yaw - base) / period)
            yaw = base + k * period
            while yaw > math.pi / 2 + 1e-9 and yaw - period >= YAW_RANGE[0]:
                yaw -= period
            while yaw < -math.pi / 2 - 1e-9 and yaw + period <= YAW_RANGE[1]:
                yaw += period
        return np.array([g[0], g[1], z, yaw])

    def target_top(self) -> float:
        tgt = self.layout.target_object
        return self.p.getBasePositionAndOrientation(tgt.body)[0][2] + tgt.spec.height

    def target_lift(self) -> float:
        tgt = self.layout.target_object
        return self.p.getBasePositionAndOrientation(tgt.body)[0][2] - tgt.rest_z
