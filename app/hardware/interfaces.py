"""What the application talks to: an arm, a gripper, an RGB-D camera and a clock.

The MuJoCo fakes (sim_fakes/) and the real adapters (UR5e, Robotiq 2F-85, D455) implement these.
Poses are 4x4 homogeneous transforms in the arm's base frame, metres and radians.
"""

from __future__ import annotations

import abc
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from app.hardware.motion_guard import MotionGuard


@dataclass(frozen=True)
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])


@dataclass(frozen=True)
class Frame:
    rgb: np.ndarray  # H x W x 3, uint8
    depth_m: np.ndarray  # H x W, float32 metres along the optical axis; 0 where there is no data
    intrinsics: Intrinsics
    timestamp: float  # seconds on the rig's clock


@dataclass(frozen=True)
class ArmHealth:
    ok: bool
    message: str = "ok"


class MotionAborted(Exception):
    """A motion was not started, or was stopped early with capped deceleration, because the watch
    condition (a human partner's activity) came true. The arm is at rest."""


class Arm(abc.ABC):
    """A robot arm moving its tool centre point (TCP) on straight lines.

    Every motion goes through move_linear, which asks the MotionGuard first: no adapter can send a
    pose outside the workspace or a speed above the cap. Inside `watching(condition)`, adapters poll
    the condition before and during every motion and stop (MotionAborted) when it holds.
    """

    def __init__(self, guard: MotionGuard):
        self.guard = guard
        self._abort_if: Callable[[], bool] | None = None

    @contextmanager
    def watching(self, abort_if: Callable[[], bool]) -> Iterator[None]:
        self._abort_if = abort_if
        try:
            yield
        finally:
            self._abort_if = None

    def _should_abort(self) -> bool:
        return self._abort_if is not None and self._abort_if()

    def move_linear(self, T_base_tcp: np.ndarray, speed: float) -> None:
        """Move the TCP on a straight line to T_base_tcp at `speed` m/s (capped); blocks until done."""
        capped = self.guard.admit(self.tcp_pose(), T_base_tcp, speed)
        self._move_linear(T_base_tcp, capped, self.guard.max_acceleration)

    @abc.abstractmethod
    def _move_linear(self, T_base_tcp: np.ndarray, speed: float, acceleration: float) -> None: ...

    @abc.abstractmethod
    def tcp_pose(self) -> np.ndarray: ...

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop any motion now (decelerate to rest). Safe to call at any time, more than once."""

    @abc.abstractmethod
    def health(self) -> ArmHealth: ...

    def close(self) -> None:
        """Stop and release the connection."""
        self.stop()


class Gripper(abc.ABC):
    @abc.abstractmethod
    def open(self) -> None: ...

    @abc.abstractmethod
    def close(self) -> bool:
        """Close the fingers; True when something (the rope) is held between them."""

    @abc.abstractmethod
    def is_grasping(self) -> bool: ...


class RGBDCamera(abc.ABC):
    @abc.abstractmethod
    def read(self) -> Frame: ...

    def close(self) -> None:
        pass


class Clock(abc.ABC):
    """Time for the rig: wall time on real hardware, simulation time in fake mode."""

    @abc.abstractmethod
    def now(self) -> float: ...

    @abc.abstractmethod
    def sleep(self, seconds: float) -> None: ...
