"""The rig: the agents (arm, gripper, camera, calibration) and the clock one episode runs on.

`open_episode` is the one factory between the application and the hardware. Only there does `app/`
reach into `sim_fakes/`, and only when the user asked for the fake world (--fake) or the simulated
camera (--camera fake, the MuJoCo world following arms driven through ur-rtde).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from app.errors import UserError
from app.hardware.interfaces import Arm, Clock, Gripper, RGBDCamera
from app.hardware.motion_guard import MotionGuard
from app.workspace import Workspace
from calibration.agent_calibration import AgentCalibration

REPLAY_WAIT_MS = 5000  # one pipeline wait of a replayed recording (see _open_hardware_rig)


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
            disconnect = getattr(agent.gripper, "disconnect", None)  # a networked gripper's socket
            if disconnect is not None:
                steps.append(disconnect)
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


@dataclass(frozen=True)
class RigRequest:
    fake: bool
    robot: str | None = None
    camera: str | None = None  # "d455", or "fake": the simulated camera on a world following the arms
    n_agents: int = 2
    human: str | None = None  # None: robots only; "sim": the simulated human partner (fake world)
    human_behaviour: str = "cooperative"
    task: str = "goal-reaching"  # which scenario family the fake world draws (app/tasks.py)
    episode_index: int = 0  # the episode's place in its task's series (distant-acquisition: the distance)
    rope_attached: bool = False  # DeRi-Bot: each gripper holds its rope's end from the start
    agents: tuple[AgentSpec, ...] = ()  # hardware: one per arm
    target_xy: tuple[float, float] | None = None  # where the box should go, world frame (real cameras)
    confirm: Callable[[str], bool] = field(default=never_confirms, compare=False)


def motion_guard(settings, spec: AgentSpec | None = None) -> MotionGuard:
    """The guard every motion of one agent passes: the run's limits, or the agent's own."""
    spec = spec or AgentSpec("", "")
    return MotionGuard(spec.workspace or settings.workspace,
                       spec.max_speed if spec.max_speed is not None else settings.max_speed,
                       spec.max_acceleration if spec.max_acceleration is not None else settings.max_acceleration)


class WallClock(Clock):
    """Real time, for real arms: waiting waits."""

    def __init__(self):
        self._t0 = time.monotonic()

    def now(self) -> float:
        return time.monotonic() - self._t0

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)


def open_episode(request: RigRequest, settings, seed: int) -> Rig:
    """A rig ready for one episode: a freshly drawn fake world, the UR5e arms driving a fresh MuJoCo
    world that the simulated cameras render, or the lab's arms and cameras."""
    if request.fake:
        from sim_fakes.rig import build_fake_rig  # sim_fakes only for --fake and --camera fake

        return build_fake_rig(request, seed, settings)
    if request.camera == "fake":
        from sim_fakes.rig import build_world_following_rig

        return build_world_following_rig(request, seed, settings)
    return _open_hardware_rig(request, settings, seed)


def _open_hardware_rig(request: RigRequest, settings, seed: int) -> Rig:
    """UR5e arms with their Robotiq grippers, and a D455 (or its recording) per agent, each with the
    calibration file `deri calibrate` wrote for it. Cameras open first: a missing camera is found
    before any control script runs on an arm."""
    from app.hardware.d455 import D455Camera, D455Settings
    from app.hardware.ur5e import open_ur5e_agent
    from calibration.files import load_calibration

    clock = WallClock()
    opened: list[Callable[[], None]] = []
    agents = []
    try:
        cameras, calibrations, specs = [], [], []
        for spec in request.agents:  # app.rig_config.hardware_request saw to target and calibration files
            calibration, extras = load_calibration(spec.calibration)
            spec = _calibrated(spec, extras)
            # A replay hands out every recorded frame in order, one per read: at the episode's pace,
            # so each look sees the next frame, however long the arms took in between. It keeps no
            # frame rate, so its waits are long: on a loaded machine the file's first frames took over
            # the live camera's 3 x 1 s, and the replay was given up as ended.
            camera_settings = D455Settings(real_time=False, wait_timeout_ms=REPLAY_WAIT_MS) if spec.replay \
                else D455Settings()
            camera = D455Camera(spec.camera_serial, camera_settings, replay=spec.replay,
                                record=_episode_recording(spec.record, seed), clock=clock)
            opened.append(camera.close)
            cameras.append(camera)
            calibrations.append(calibration)
            specs.append(spec)
        for spec, camera, calibration in zip(specs, cameras, calibrations):
            arm, gripper = open_ur5e_agent(spec.host, motion_guard(settings, spec))
            opened.extend([arm.close, gripper.disconnect])
            agents.append(Agent(spec.name, arm, gripper, camera, calibration, spec.rope_length_m))
    except BaseException:
        run_all(list(reversed(opened)), reraise=False)
        raise
    return Rig(agents=agents, clock=clock, target_world=np.array(request.target_xy, dtype=float),
               confirm=request.confirm)


def _episode_recording(path: str | None, seed: int) -> str | None:
    """FILE.db3 -> FILE-seed0007.db3: every episode opens its camera anew, and must not overwrite
    the recording of the one before."""
    if path is None:
        return None
    p = Path(path)
    return str(p.with_name(f"{p.stem}-seed{seed:04d}{p.suffix}"))


def _calibrated(spec: AgentSpec, extras: dict) -> AgentSpec:
    """The agent as its calibration file completes it: the camera the calibration was made with, and
    the workspace its reach step measured (unless the rig config sets the agent's own)."""
    serial = extras["camera_serial"]
    if spec.camera_serial is not None and serial is not None and spec.camera_serial != serial:
        raise UserError(f"agent {spec.name}: camera {spec.camera_serial} is asked for, but {spec.calibration} was "
                        f"made with camera {serial}; calibrate this camera or name {serial}")
    return replace(spec, camera_serial=spec.camera_serial or serial, workspace=spec.workspace or extras["workspace"])
