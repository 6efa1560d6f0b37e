"""The rig: the agents (arm, gripper, camera, calibration) and the clock one episode runs on.

`open_episode` is the one factory between the application and the hardware. Only there does `app/`
reach into `sim_fakes/`, and only when the user asked for --fake.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from app.errors import NotAvailableYet
from app.hardware.interfaces import Arm, Clock, Gripper, RGBDCamera
from calibration.agent_calibration import AgentCalibration


@dataclass
class Agent:
    name: str
    arm: Arm
    gripper: Gripper
    camera: RGBDCamera
    calibration: AgentCalibration


@dataclass
class WorldTruth:
    """What only a simulator knows: used for metrics and plots, never by the policies."""

    box_position: Callable[[], np.ndarray]
    rope_points: Callable[[int], np.ndarray]
    human: object | None = None  # the simulated human partner, whose actions tests check against


@dataclass
class Rig:
    agents: list[Agent]
    clock: Clock
    target_world: np.ndarray  # (x, y) the box should reach
    truth: WorldTruth | None = None
    on_close: list[Callable[[], None]] = field(default_factory=list)
    monitors: list[RGBDCamera] = field(default_factory=list)  # cameras watching for a human partner

    def stop_all(self) -> None:
        """Stop every arm; called on every way out of a run."""
        for agent in self.agents:
            agent.arm.stop()

    def close(self) -> None:
        try:
            self.stop_all()
        finally:
            for agent in self.agents:
                agent.arm.close()
                agent.camera.close()
            for hook in self.on_close:
                hook()

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclass(frozen=True)
class RigRequest:
    fake: bool
    robot: str | None = None
    camera: str | None = None
    n_agents: int = 2
    human: str | None = None  # None: robots only; "sim": the simulated human partner (fake world)
    human_behaviour: str = "cooperative"


def open_episode(request: RigRequest, settings, seed: int) -> Rig:
    """A rig ready for one episode: a freshly drawn fake world, or the lab's hardware."""
    if request.fake:
        from sim_fakes.rig import build_fake_rig  # the only import of sim_fakes in app/

        return build_fake_rig(request, seed, settings)
    raise NotAvailableYet(
        f"--robot {request.robot} --camera {request.camera}: the real UR5e and D455 adapters are not "
        "built yet (tracked in the hardware issue); use --fake for the MuJoCo stand-in"
    )
