"""Simulation time: sleeping steps the physics, so a wait costs no wall time."""

from __future__ import annotations

from app.hardware.interfaces import Clock
from sim_fakes.world import SimWorld


class SimClock(Clock):
    def __init__(self, world: SimWorld):
        self.world = world

    def now(self) -> float:
        return self.world.time

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.world.step(seconds)
