"""The one place every motion command passes: workspace box, reach and speed cap, for straight moves
of the tool and for joint moves (the ready pose); and, where the operator asked for it, their yes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from app.core.errors import Fault
from app.core.ur5e import MAX_JOINT_ACCELERATION, MAX_JOINT_SPEED
from app.core.workspace import Workspace

JOINT_SAMPLE_RAD = np.radians(1.0)  # a joint move's path is checked at least every degree of its leading joint

# Asked before a motion that the guard admitted, with what it is ("linear move to ..."); raises to refuse it.
Approver = Callable[[str], None]


class PoseRefused(Fault):
    """A commanded pose is outside the workspace or beyond reach; nothing was sent to the arm."""


@dataclass(frozen=True)
class JointMotion:
    """How an admitted joint move is to be made: the leading joint's speed and acceleration."""

    speed: float  # rad/s
    acceleration: float  # rad/s^2
    T_end: np.ndarray  # where the tool ends, base frame


@dataclass(frozen=True)
class MotionGuard:
    workspace: Workspace
    max_speed: float  # m/s TCP
    max_acceleration: float  # m/s^2
    approve: Approver | None = field(default=None, compare=False)

    @classmethod
    def from_settings(cls, settings, workspace: Workspace | None = None, max_speed: float | None = None,
                      max_acceleration: float | None = None) -> "MotionGuard":
        """The guard of one arm: the run's settings, with this arm's own limits where it has them."""
        return cls(workspace or settings.workspace,
                   max_speed if max_speed is not None else settings.max_speed,
                   max_acceleration if max_acceleration is not None else settings.max_acceleration)

    def admit(self, T_from: np.ndarray, T_to: np.ndarray, speed: float) -> float:
        """The speed to use for a straight move T_from -> T_to, or PoseRefused naming the limit."""
        if not np.all(np.isfinite(T_to)) or not np.isfinite(speed):
            raise PoseRefused("refused a motion with a non-finite pose or speed")
        if speed <= 0:
            raise PoseRefused(f"refused a motion at speed {speed} m/s: it must be positive")
        R = T_to[:3, :3]
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
            raise PoseRefused("refused a pose whose rotation is not orthonormal")
        if np.linalg.det(R) < 0:  # orthonormal, but a mirror image: no tool can take that orientation
            raise PoseRefused("refused a pose whose rotation is a reflection (determinant -1)")
        why = self.workspace.segment_violation(T_from[:3, 3], T_to[:3, 3])
        if why is not None:
            p = T_to[:3, 3]
            raise PoseRefused(f"refused TCP pose ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m: {why}")
        capped = min(speed, self.max_speed)
        if self.approve is not None:
            self.approve(f"straight move of the tool to {_xyz(T_to[:3, 3])} m (base frame) at {capped:.3f} m/s")
        return capped

    def admit_joint_move(self, q_from, q_to, speed: float, forward: Callable[[np.ndarray], np.ndarray],
                         acceleration: float = MAX_JOINT_ACCELERATION) -> JointMotion:
        """How to move the joints from q_from to q_to (rad; all start and stop together, as UR's moveJ
        does), or PoseRefused naming the limit. The tool (`forward(q)`: T_base_tcp) must end inside the
        workspace; on the way it may go no further from the shoulder than the reach, nor below the
        floor of the box, except where it already is when it starts (a move from outside, such as UR's
        home pose, only comes closer). The leading joint's speed and acceleration are capped at the
        UR5e's joint limits and so that the tool moves no faster than max_speed (and accelerates no
        harder than max_acceleration) anywhere on the path."""
        q_from, q_to = (np.asarray(q, dtype=float).reshape(-1) for q in (q_from, q_to))
        if q_from.shape != (6,) or q_to.shape != (6,):
            raise PoseRefused("refused a joint move: it needs six joint angles")
        if not (np.all(np.isfinite(q_from)) and np.all(np.isfinite(q_to)) and np.isfinite(speed)
                and np.isfinite(acceleration)):
            raise PoseRefused("refused a joint move with a non-finite joint angle, speed or acceleration")
        if speed <= 0 or acceleration <= 0:
            raise PoseRefused(f"refused a joint move at {speed} rad/s and {acceleration} rad/s^2: both must be "
                              "positive")
        if np.any(np.abs(q_to) > 2 * np.pi + 1e-9):
            raise PoseRefused(f"refused joints {_degrees(q_to)} deg: a UR5e joint turns at most +-360 deg")
        leading = float(np.max(np.abs(q_to - q_from)))
        samples = max(2, int(np.ceil(leading / JOINT_SAMPLE_RAD)) + 1)
        path = q_from + np.linspace(0.0, 1.0, samples)[:, None] * (q_to - q_from)
        tcp = np.array([forward(q)[:3, 3] for q in path])
        T_end = forward(q_to)
        why = self.workspace.violation(T_end[:3, 3])
        if why is not None:
            raise PoseRefused(f"refused joints {_degrees(q_to)} deg: the tool would end at "
                              f"{_xyz(T_end[:3, 3])} m, where {why}")
        centre = np.array(self.workspace.centre)
        distance = np.linalg.norm(tcp - centre, axis=1)
        reach = max(self.workspace.reach, float(distance[0]))
        floor = min(self.workspace.box_min[2], float(tcp[0, 2]))
        out = np.flatnonzero((distance > reach + 1e-9) | (tcp[:, 2] < floor - 1e-9))
        if len(out):
            p = tcp[out[0]]
            what = (f"{distance[out[0]]:.3f} m from the shoulder, beyond the reach of {reach:.3f} m"
                    if distance[out[0]] > reach + 1e-9 else f"below the floor of the workspace (z {floor:.3f} m)")
            raise PoseRefused(f"refused joints {_degrees(q_to)} deg: on the way the tool passes {_xyz(p)} m, "
                              f"{what}")
        # metres the tool travels per radian of the leading joint, at its worst along the path
        steps = np.abs(np.diff(path, axis=0)).max(axis=1)
        travel = np.linalg.norm(np.diff(tcp, axis=0), axis=1)
        lever = float(np.max(travel / np.maximum(steps, 1e-12))) if leading > 1e-12 else 0.0
        capped_speed = min(speed, MAX_JOINT_SPEED, self.max_speed / lever if lever > 1e-9 else np.inf)
        capped_acceleration = min(acceleration, MAX_JOINT_ACCELERATION,
                                  self.max_acceleration / lever if lever > 1e-9 else np.inf)
        if self.approve is not None:
            self.approve(f"joint move to {_degrees(q_to)} deg (the tool to {_xyz(T_end[:3, 3])} m, base frame) "
                         f"at {np.degrees(capped_speed):.0f} deg/s")
        return JointMotion(float(capped_speed), float(capped_acceleration), T_end)


def _xyz(p) -> str:
    return "(" + ", ".join(f"{float(v):.3f}" for v in p) + ")"


def _degrees(q) -> str:
    return "(" + ", ".join(f"{float(np.degrees(v)):.1f}" for v in q) + ")"
