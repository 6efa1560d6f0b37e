"""The iterative grasp-pull (IGP) primitive on one agent's arm and gripper (paper, Section III-B).

Above the grasp point, descend, close; if the rope is held, move through the pull path at the slow
pull speed, open, lift clear and retreat out of the camera's view. Each phase is told to `status`
(approach, descend, close, pull with the fraction of its path done, release, retreat), for the
operator's status line.
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from app.hardware.interfaces import Arm, Clock, Gripper
from app.policy.base import IGPAction
from app.core.settings import Settings
from app.core.ur5e import tool_down_pose

ARC_CLEARANCE = 0.2  # free moves go around the base this far outside the minimum radius
ARC_STEP = np.radians(30.0)

# (phase, fraction done or None): "approach", "descend", "close", "pull" (0..1), "release", "retreat"
Status = Callable[[str, "float | None"], None]


def no_status(phase: str, fraction: float | None = None) -> None:
    """No status line to keep."""


@dataclass(frozen=True)
class IGPResult:
    grasped: bool


def route(settings: Settings, a: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """Waypoints from a to b; around the base on an arc when the straight line would cross it."""
    if settings.workspace.segment_violation(a, b) is None:
        return [b]
    radius = settings.workspace.min_radius + ARC_CLEARANCE
    start, end = np.arctan2(a[1], a[0]), np.arctan2(b[1], b[0])
    turn = np.arctan2(np.sin(end - start), np.cos(end - start))
    steps = max(1, int(np.ceil(abs(turn) / ARC_STEP)))
    z = max(a[2], b[2])
    arc = [np.array([radius * np.cos(start + turn * k / steps), radius * np.sin(start + turn * k / steps), z])
           for k in range(steps + 1)]
    return arc + [b]


def move_to(arm: Arm, settings: Settings, p: np.ndarray, speed: float) -> None:
    for waypoint in route(settings, arm.tcp_pose()[:3, 3], np.asarray(p, dtype=float)):
        arm.move_linear(tool_down_pose(waypoint), speed)


def retreat(arm: Arm, settings: Settings, status: Status = no_status) -> None:
    """Lift clear of the rope, then go to the retreat pose out of the camera's view."""
    p = arm.tcp_pose()[:3, 3]
    if np.linalg.norm(p - np.array(settings.retreat_xyz)) < 1e-3:
        return
    status("retreat", None)
    if p[2] < settings.approach_height:
        arm.move_linear(tool_down_pose(np.array([p[0], p[1], settings.approach_height])), settings.max_speed)
    move_to(arm, settings, np.array(settings.retreat_xyz), settings.max_speed)


def pull_through(arm: Arm, waypoints, speed: float, status: Status = no_status,
                 to_pose: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
    """Move through the waypoints at `speed`, telling `status` the fraction of the path's length done
    (during each move too, where the arm reports its polls: the UR5e adapter's on_poll)."""
    to_pose = to_pose or (lambda p: tool_down_pose(p))
    points = [arm.tcp_pose()[:3, 3].copy()] + [np.asarray(w, dtype=float) for w in waypoints]
    lengths = [float(np.linalg.norm(b - a)) for a, b in zip(points, points[1:])]
    total = max(sum(lengths), 1e-9)
    done = 0.0
    status("pull", 0.0)
    for a, b, length in zip(points, points[1:], lengths):
        target = to_pose(b)
        with _reporting_progress(arm, status, a, b, done, length, total):
            arm.move_linear(target, speed)
        done += length
        status("pull", min(done / total, 1.0))


@contextmanager
def _reporting_progress(arm: Arm, status: Status, a: np.ndarray, b: np.ndarray, done: float, length: float,
                        total: float) -> Iterator[None]:
    """While one leg a -> b moves, the arm's polls (if it has them) say how far along the path it is."""
    if status is no_status or not hasattr(arm, "on_poll"):
        yield
        return
    previous = arm.on_poll
    direction = (b - a) / max(length, 1e-9)

    def poll(T_base_tcp: np.ndarray, q: np.ndarray) -> None:
        if previous is not None:
            previous(T_base_tcp, q)  # a world following the arm keeps following it
        along = float(np.clip((T_base_tcp[:3, 3] - a) @ direction, 0.0, length))
        status("pull", min((done + along) / total, 1.0))

    arm.on_poll = poll
    try:
        yield
    finally:
        arm.on_poll = previous


def execute_igp(arm: Arm, gripper: Gripper, clock: Clock, action: IGPAction, settings: Settings,
                status: Status = no_status) -> IGPResult:
    grasp = np.asarray(action.grasp, dtype=float)
    above = grasp + np.array([0.0, 0.0, settings.approach_height])
    gripper.open()
    status("approach", None)
    move_to(arm, settings, above, settings.max_speed)
    status("descend", None)
    arm.move_linear(tool_down_pose(grasp), settings.max_speed / 2)
    status("close", None)
    grasped = gripper.close()
    if grasped:
        pull_through(arm, action.pull_path, settings.pull_speed, status)
    status("release", None)
    gripper.open()
    retreat(arm, settings, status)
    clock.sleep(settings.settle_time)
    return IGPResult(grasped)
