"""A UR5e in the MuJoCo world: straight TCP lines at a capped speed, refusing what it cannot reach."""

from __future__ import annotations

import functools

import numpy as np

from app.hardware.ur5e import kinematics as ur5e
from app.hardware.interfaces import Arm, ArmHealth, MotionAborted
from app.hardware.motion_guard import MotionGuard, PoseRefused
from app.core.ur5e import tool_down_pose
from sim_fakes.world import HOME_Q, TCP_OFFSET, SimWorld


def _tcp_offset() -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = TCP_OFFSET
    return T


def _rotvec(R: np.ndarray) -> np.ndarray:
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(angle))
    return axis * angle


def _rotation(rotvec: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(rotvec)
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def trapezoid_progress(t: float, distance: float, speed: float, acceleration: float) -> float:
    """Distance travelled at time t along a line with a trapezoidal speed profile."""
    t_acc = speed / acceleration
    if distance < speed * t_acc:  # never reaches full speed: a triangle profile
        t_acc = np.sqrt(distance / acceleration)
        speed = acceleration * t_acc
    t_total = 2 * t_acc + (distance - speed * t_acc) / speed
    t = min(max(t, 0.0), t_total)
    if t < t_acc:
        return 0.5 * acceleration * t * t
    if t > t_total - t_acc:
        r = t_total - t
        return distance - 0.5 * acceleration * r * r
    return 0.5 * acceleration * t_acc * t_acc + speed * (t - t_acc)


def trapezoid_duration(distance: float, speed: float, acceleration: float) -> float:
    t_acc = speed / acceleration
    if distance < speed * t_acc:
        return 2 * np.sqrt(distance / acceleration)
    return 2 * t_acc + (distance - speed * t_acc) / speed


@functools.lru_cache(maxsize=8)
def _start_joints(start_xyz: tuple[float, float, float]) -> np.ndarray | None:
    """Joint angles of the tool-down start pose, solved once per pose: from HOME_Q the solver needs its
    slow retries (about 0.2 s), and data generation builds an arm for every scene."""
    return ur5e.inverse(tool_down_pose(start_xyz), HOME_Q, _tcp_offset())


ABORT_POLL_PERIOD = 0.5  # s of simulation between checks of the watch condition during a motion


class FakeArm(Arm):
    def __init__(self, world: SimWorld, agent: int, guard: MotionGuard, start_xyz=(0.0, 0.5, 0.4),
                 instant_free_moves: bool = False, pull_short_m: float = 0.0):
        super().__init__(guard)
        self.world = world
        self.agent = agent
        # A reality-gap shift (sim_fakes/shifts.py): every motion holding the rope stops this far
        # before its goal, on its line, as an arm that settles short under the rope's tension.
        self.pull_short_m = pull_short_m
        # Data generation skips the simulated time of empty-handed moves: the mocap arm touches
        # nothing, so the physics would only idle while it travels. Moves holding the rope always run.
        self.instant_free_moves = instant_free_moves
        self._grasps = [e for e in range(world.model.neq) if world.model.equality(e).name.startswith(f"grasp{agent}_")]
        self._T = tool_down_pose(start_xyz)
        q = _start_joints(tuple(float(v) for v in start_xyz))
        if q is None:
            raise ValueError(f"the fake arm cannot start at {start_xyz}: no joint solution")
        self.q = q.copy()
        self.gripper_opening = 0.085
        self.motions: list[tuple[float, float, bool]] = []  # (start, end, aborted), sim time: the truth tests check
        self.world.pose_arm(agent, self.q, self.gripper_opening)

    def tcp_pose(self) -> np.ndarray:
        return self._T.copy()

    def holding(self) -> bool:
        """Whether this arm's hand holds a rope link."""
        return bool(self.world.data.eq_active[self._grasps].any())

    def _short_of(self, T_goal: np.ndarray) -> np.ndarray:
        """The goal of a motion holding the rope, pull_short_m back towards where it starts."""
        delta = T_goal[:3, 3] - self._T[:3, 3]
        distance = float(np.linalg.norm(delta))
        T = T_goal.copy()
        T[:3, 3] = self._T[:3, 3] + delta * (max(distance - self.pull_short_m, 0.0) / distance if distance else 0.0)
        return T

    def _move_linear(self, T_goal: np.ndarray, speed: float, acceleration: float) -> None:
        if self.pull_short_m > 0.0 and self.holding():
            T_goal = self._short_of(T_goal)
        q_goal = ur5e.inverse(T_goal, self.q, _tcp_offset())
        if q_goal is None:
            p = T_goal[:3, 3]
            raise PoseRefused(
                f"refused TCP pose ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m: no joint solution for that orientation"
            )
        T_start = self._T
        delta = T_goal[:3, 3] - T_start[:3, 3]
        distance = float(np.linalg.norm(delta))
        turn = _rotvec(T_goal[:3, :3] @ T_start[:3, :3].T)
        # Rotation-only moves still take time: treat 1 rad like 0.2 m of travel.
        path = max(distance, 0.2 * float(np.linalg.norm(turn)), 1e-4)
        duration = trapezoid_duration(path, speed, acceleration)
        t0 = self.world.time
        T_world_base = self.world.T_world_base[self.agent]
        hand = f"hand{self.agent}"

        turning = bool(np.linalg.norm(turn) > 1e-9)

        def pose_at(distance: float) -> np.ndarray:
            s = distance / path
            T = T_start.copy()
            if turning:
                T[:3, :3] = _rotation(s * turn) @ T_start[:3, :3]
            T[:3, 3] += s * delta
            return T

        def follow(t: float) -> None:  # runs every physics step: keep it lean
            self._T = pose_at(trapezoid_progress(t - t0, path, speed, acceleration))
            self.world.set_mocap(hand, T_world_base @ self._T)

        if self._should_abort():  # never start a motion while the watch condition holds
            raise MotionAborted("motion not started: the watch condition holds")
        if self.instant_free_moves and not self.holding():
            self.motions.append((t0, t0, False))
            self._T, self.q = T_goal.copy(), q_goal
            self.world.pose_arm(self.agent, self.q, self.gripper_opening)
            return
        elapsed = 0.0
        while elapsed < duration - 1e-9:
            chunk = min(ABORT_POLL_PERIOD, duration - elapsed)
            self.world.step(chunk, on_step=follow)
            elapsed = self.world.time - t0
            if elapsed < duration - 1e-9 and self._should_abort():
                self._decelerate(t0, path, speed, acceleration, pose_at, T_world_base)
                self.motions.append((t0, self.world.time, True))
                raise MotionAborted("motion stopped: the watch condition came true")
        self.motions.append((t0, self.world.time, False))
        self._T = T_goal.copy()
        self.q = q_goal
        self.world.pose_arm(self.agent, self.q, self.gripper_opening)

    def _decelerate(self, t0, path, speed, acceleration, pose_at, T_world_base) -> None:
        """Brake along the line at the capped acceleration, from where and how fast the TCP is now."""
        now = self.world.time - t0
        done = trapezoid_progress(now, path, speed, acceleration)
        dt = self.world.model.opt.timestep
        v = (done - trapezoid_progress(now - dt, path, speed, acceleration)) / dt
        t_brake = v / acceleration
        t1 = self.world.time

        def brake(t: float) -> None:
            tau = min(t - t1, t_brake)
            self._T = pose_at(min(done + v * tau - 0.5 * acceleration * tau * tau, path))
            self.world.set_mocap(f"hand{self.agent}", T_world_base @ self._T)

        if t_brake > 0:
            self.world.step(t_brake, on_step=brake)
        q = ur5e.inverse(self._T, self.q, _tcp_offset())
        if q is not None:
            self.q = q
        self.world.pose_arm(self.agent, self.q, self.gripper_opening)

    def stop(self) -> None:
        # Moves are simulated to completion inside _move_linear, so at any other time the arm is at rest.
        pass

    def health(self) -> ArmHealth:
        ok = bool(np.all(np.isfinite(self.world.data.qpos)))
        return ArmHealth(ok, "ok" if ok else "simulation diverged")
