"""The two moving primitives an action can ask for, on one agent's arm and gripper.

- IGP (app/control/igp.py): grasp the rope, pull, let go, retreat.
- DeRi-Bot's pull (Wang & Qureshi 2023), an action whose grasp is None: the rope's end is already in
  the gripper, and the arm moves it through the pull path at the pull speed. Nothing is grasped or
  released, and the arm stays where the pull ends, holding the rope for the next pull.
"""

from __future__ import annotations

import numpy as np

from app.hardware.interfaces import Arm, Clock, Gripper
from app.control.igp import IGPResult, Status, no_status, execute_igp, route
from app.core.ur5e import tool_down_pose
from app.policy.base import IGPAction
from app.core.settings import Settings


def execute_action(arm: Arm, gripper: Gripper, clock: Clock, action: IGPAction, settings: Settings,
                   status: Status = no_status) -> IGPResult:
    """`status` is told each phase as it starts (app/control/igp.py: Status)."""
    if action.grasp is None:
        return execute_held_pull(arm, gripper, clock, action, settings, status)
    return execute_igp(arm, gripper, clock, action, settings, status)


def execute_held_pull(arm: Arm, gripper: Gripper, clock: Clock, action: IGPAction, settings: Settings,
                      status: Status = no_status) -> IGPResult:
    """Move the held rope end through the pull path. A leg that would leave the workspace stops at its
    edge: a held rope cannot be put down and taken up again, so a refused pose would end DeRi-Bot's
    episode for good. IGPResult.grasped: whether the gripper still holds the rope."""
    workspace = settings.workspace
    status("pull", 0.0)
    for k, waypoint in enumerate(action.pull_path):
        start = arm.tcp_pose()[:3, 3]
        goal = workspace.project(np.asarray(waypoint, dtype=float))
        for p in route(settings, start, goal):
            here = arm.tcp_pose()[:3, 3]
            arm.move_linear(tool_down_pose(workspace.clip_segment(here, p)), settings.pull_speed)
        status("pull", (k + 1) / len(action.pull_path))
    clock.sleep(settings.settle_time)
    return IGPResult(gripper.is_grasping())
