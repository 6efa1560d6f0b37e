"""The iterative grasp-pull (IGP) primitive on one agent's arm and gripper (paper, Section III-B).

Above the grasp point, descend, close; if the rope is held, move through the pull path at the slow
pull speed, open, lift clear and retreat out of the camera's view.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.hardware.interfaces import Arm, Clock, Gripper
from app.policy.types import IGPAction
from app.settings import Settings

TOOL_DOWN = np.diag([1.0, -1.0, -1.0])  # TCP z axis pointing at the floor


def tool_down_pose(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = TOOL_DOWN
    T[:3, 3] = p
    return T


@dataclass(frozen=True)
class IGPResult:
    grasped: bool


def retreat(arm: Arm, settings: Settings) -> None:
    """Lift clear of the rope, then go to the retreat pose out of the camera's view."""
    p = arm.tcp_pose()[:3, 3]
    clear_z = max(p[2], settings.approach_height)
    if p[2] < clear_z:
        arm.move_linear(tool_down_pose(np.array([p[0], p[1], clear_z])), settings.max_speed)
    arm.move_linear(tool_down_pose(np.array(settings.retreat_xyz)), settings.max_speed)


def execute_igp(arm: Arm, gripper: Gripper, clock: Clock, action: IGPAction, settings: Settings) -> IGPResult:
    grasp = np.asarray(action.grasp, dtype=float)
    above = grasp + np.array([0.0, 0.0, settings.approach_height])
    gripper.open()
    arm.move_linear(tool_down_pose(above), settings.max_speed)
    arm.move_linear(tool_down_pose(grasp), settings.max_speed / 2)
    grasped = gripper.close()
    if grasped:
        for waypoint in action.pull_path:
            arm.move_linear(tool_down_pose(np.asarray(waypoint, dtype=float)), settings.pull_speed)
    gripper.open()
    retreat(arm, settings)
    clock.sleep(settings.settle_time)
    return IGPResult(grasped)
