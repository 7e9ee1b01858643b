"""The scripted demonstrator: a waypoint controller that reads the privileged state of the cell.

It stands in for the paper's motion-planner demonstrations. It sees the target's true pose (never
the images), so lighting, mat colour and distractors do not affect it; the table height does only
through geometry (the target sits higher). Phases, each one waypoint for the cell's planner:

1. ``hover``: above the target (10 cm over its top), gripper open, yaw aligned  -> mode 0 (free space)
2. ``descend``: to the grasp point                                             -> mode 1 (near the object)
3. ``close``: close the gripper in place (attach-on-close checks the tolerances) -> mode 1
4. ``lift``: 15 cm straight up, gripper closed, until the episode succeeds      -> mode 1

If the grasp failed (nothing attached after closing), it opens, rises and starts again.
"""
from __future__ import annotations

import numpy as np

from roboart.core.observations import Observation

from .planner import reached

HOVER = 0.10  # above the target's top
LIFT = 0.15


class ScriptedController:
    """Controller protocol (``reset``/``act``) plus ``bind(cell)``, which ``run_episode`` calls."""

    name = "scripted"

    def __init__(self) -> None:
        self.cell = None
        self.phase = "hover"

    def bind(self, cell) -> None:
        self.cell = cell

    def reset(self, seed: int) -> None:
        self.phase = "hover"
        self._last: tuple | None = None

    def _waypoint(self, phase: str) -> tuple[np.ndarray, float, int]:
        cell = self.cell
        grasp = cell.target_grasp_pose()
        if phase == "hover":
            z = max(cell.target_top() + HOVER, grasp[2] + HOVER)
            return np.array([grasp[0], grasp[1], z, grasp[3]]), 1.0, 0
        if phase == "descend":
            return grasp, 1.0, 1
        if phase == "close":
            return cell.pose.copy(), 0.0, 1
        if phase == "lift":
            base = self._lift_from
            return np.array([base[0], base[1], base[2] + LIFT, base[3]]), 0.0, 1
        if phase == "retreat":  # failed grasp: open and rise
            p = cell.pose.copy()
            p[2] = max(p[2], cell.target_top() + HOVER)
            return p, 1.0, 1
        raise AssertionError(phase)

    def act(self, obs: Observation) -> dict:
        if self.cell is None:
            raise RuntimeError("ScriptedController needs bind(cell) before act() (run_episode does it)")
        cell = self.cell
        # advance through the phases whose waypoint has been reached
        if self._last is not None and reached(cell, self._last[0], self._last[1]):
            if self.phase == "hover":
                self.phase = "descend"
            elif self.phase == "descend":
                self.phase = "close"
            elif self.phase == "close":
                if cell.attached is cell.layout.target_object:
                    self.phase, self._lift_from = "lift", cell.pose.copy()
                else:
                    self.phase = "retreat"
            elif self.phase == "retreat":
                self.phase = "hover"
        if self.phase == "lift" and cell.attached is not cell.layout.target_object:
            self.phase = "retreat"
        pose, grip, mode = self._waypoint(self.phase)
        self._last = (pose, grip)
        return {"type": "waypoint", "pose": pose.astype(np.float32), "gripper": float(grip), "mode": mode,
                "phase": self.phase}
