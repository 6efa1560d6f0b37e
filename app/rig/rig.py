"""The rig: the agents (arm, gripper, camera, calibration) and the clock one episode runs on.

Plain assembly and lifecycle; which devices fill it (fake or real) is decided in app.rig.devices.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from app.hardware.interfaces import Arm, Clock, Gripper, RGBDCamera
from app.hardware.motion_guard import MotionGuard
from app.core import checks
from app.core.errors import InvalidValue
from app.core.ur5e import MAX_TCP_ACCELERATION, MAX_TCP_SPEED
from app.core.workspace import Workspace
from calibration.agent_calibration import AgentCalibration

MAX_ROPE_M = 100.0


@dataclass
class Agent:
    name: str
    arm: Arm
    gripper: Gripper
    camera: RGBDCamera
    calibration: AgentCalibration
    # The rope tied to this agent, from the box to its free end (m): measured once in the lab, the
    # scenario's in the fake world; None: unknown (the learned policy then does not guard its reach).
    rope_length_m: float | None = None


@dataclass
class WorldTruth:
    """What only a simulator knows: used for metrics and plots, never by the policies."""

    box_position: Callable[[], np.ndarray]
    rope_points: Callable[[int], np.ndarray]
    human: object | None = None  # the simulated human partner, whose actions tests check against


def never_confirms(question: str) -> bool:
    """No operator to ask: nothing that needs a person's confirmation is done."""
    return False


@dataclass
class Rig:
    agents: list[Agent]
    clock: Clock
    target_world: np.ndarray  # (x, y) the box should reach
    truth: WorldTruth | None = None
    on_close: list[Callable[[], None]] = field(default_factory=list)
    monitors: list[RGBDCamera] = field(default_factory=list)  # cameras watching for a human partner
    monitor_thresholds: list = field(default_factory=list)  # per monitor its ColourThresholds (glove); []: defaults
    # Asks the operator a yes/no question (unlocking a protective stop); True only on an explicit yes.
    confirm: Callable[[str], bool] = never_confirms

    def stop_all(self) -> None:
        """Stop every arm; called on every way out of a run."""
        for agent in self.agents:
            agent.arm.stop()

    def close(self, quiet: bool = False) -> None:
        """Stop every arm, then release arms, grippers and cameras; one failing does not keep the
        others connected. `quiet`: on the way out of another error, do not raise over it."""
        steps = [self.stop_all]
        for agent in self.agents:
            steps.append(agent.arm.close)
            steps.append(agent.gripper.disconnect)
            steps.append(agent.camera.close)
        steps.extend(self.on_close)
        run_all(steps, reraise=not quiet)

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def run_all(steps: list[Callable[[], None]], reraise: bool = True) -> None:
    """Run every step even when some raise; then re-raise the first error (when `reraise`)."""
    first: BaseException | None = None
    for step in steps:
        try:
            step()
        except BaseException as exc:  # noqa: BLE001 - re-raised below, after the rest ran
            first = first or exc
    if first is not None and reraise:
        raise first


@dataclass(frozen=True)
class AgentSpec:
    """One agent of a hardware rig, as the rig config file (or the --host/--serial flags) names it."""

    name: str
    host: str  # the UR controller's address
    camera_serial: str | None = None  # None: the only D455 connected
    calibration: str | None = None  # path of the agent's calibration file (`deri calibrate`; real cameras)
    record: str | None = None  # record the camera's streams to this .db3 file
    replay: str | None = None  # play this recording instead of a live camera
    # Hard caps in this agent's motion guard; None: the run's settings.
    max_speed: float | None = None
    max_acceleration: float | None = None
    workspace: Workspace | None = None
    rope_length_m: float | None = None  # this agent's rope, box to free end (m); None: not measured
    # The workspace fields the rig config asks for ([settings.workspace], then [agents.limits.workspace]),
    # each with where it was asked ("rig.toml: agents[0].limits.workspace.box_max"): on a calibrated rig
    # they may only tighten the calibrated workspace (app.rig.devices), the rest comes from calibration.
    workspace_keys: tuple[tuple[str, str], ...] = ()

    def __post_init__(self):
        self._check()

    def _check(self) -> None:
        """The agent's own caps: under the UR5e's limits, like the run's (app/core/settings.py)."""
        if self.max_speed is not None:
            object.__setattr__(self, "max_speed", checks.in_range(
                "max_speed", self.max_speed, "m/s", above=0.0, at_most=MAX_TCP_SPEED,
                ceiling="the UR5e's tool speed limit"))
        if self.max_acceleration is not None:
            object.__setattr__(self, "max_acceleration", checks.in_range(
                "max_acceleration", self.max_acceleration, "m/s^2", above=0.0, at_most=MAX_TCP_ACCELERATION,
                ceiling="the UR5e's tool acceleration ceiling"))
        if self.workspace is not None and not isinstance(self.workspace, Workspace):
            raise InvalidValue("workspace", f"must be a Workspace, not {type(self.workspace).__name__}")
        if self.rope_length_m is not None:
            object.__setattr__(self, "rope_length_m", checks.in_range(
                "rope_length_m", self.rope_length_m, "m", above=0.0, at_most=MAX_ROPE_M))


@dataclass(frozen=True)
class RigRequest:
    fake: bool
    robot: str | None = None
    camera: str | None = None  # "d455", or "fake": the simulated camera on a world following the arms
    n_agents: int = 2
    # None: robots only; "sim": the simulated human partner (fake world); on UR5e arms how the partner is
    # noticed: "camera" (the glove in the cameras), "keys" (a key pressed), "camera+keys"
    human: str | None = None
    human_behaviour: str = "cooperative"
    task: str = "goal-reaching"  # which scenario family the fake world draws (app/evaluation/tasks.py)
    episode_index: int = 0  # the episode's place in its task's series (distant-acquisition: the distance)
    rope_attached: bool = False  # DeRi-Bot: each gripper holds its rope's end from the start
    agents: tuple[AgentSpec, ...] = ()  # hardware: one per arm
    target_xy: tuple[float, float] | None = None  # where the box should go, world frame (real cameras)
    # A reality-gap shift of the fake world, (name, value) pairs as sim_fakes/shifts.py defines them
    # (`deri eval --fake --shift`); () for none.
    shift: tuple[tuple[str, float], ...] = ()
    confirm: Callable[[str], bool] = field(default=never_confirms, compare=False)


# RigRequest.human: the fake world's simulated partner, or on UR5e arms how a partner is noticed.
HUMAN_MODES = ("sim", "camera", "keys", "camera+keys")


def watches_cameras(human: str | None) -> bool:
    """The partner is seen in the cameras (their glove, the scene moving)."""
    return human in ("sim", "camera", "camera+keys")


def reads_keys(human: str | None) -> bool:
    """The partner (or the operator for them) presses a key in the terminal to say they act."""
    return human in ("keys", "camera+keys")


def motion_guard(settings, spec: AgentSpec | None = None) -> MotionGuard:
    """The guard every motion of one agent passes: the run's limits, or the agent's own."""
    spec = spec or AgentSpec("", "")
    return MotionGuard.from_settings(settings, spec.workspace, spec.max_speed, spec.max_acceleration)


class WallClock(Clock):
    """Real time, for real arms: waiting waits."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)
