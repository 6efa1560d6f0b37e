"""Make the MuJoCo world follow an arm that moves elsewhere (a UR5eArm talking to the emulator).

For `--robot ur5e --camera fake`: the arm is driven through ur-rtde against the controller emulator
(another process), while the simulated camera, ropes and box live in this process's SimWorld. Set
`arm.on_poll = WorldFollower(world, agent)`: at every poll of a move it puts the agent's hand where
the arm's TCP is and advances physics by the wall time that passed, so ropes held by the hand are
pulled along at the arm's real speed.
"""

from __future__ import annotations

import time

import numpy as np

from sim_fakes.world import SimWorld

MAX_CATCH_UP_S = 0.1  # after a stall, do not simulate a burst: the hand would jump through the rope


class WorldFollower:
    def __init__(self, world: SimWorld, agent: int, gripper_opening: float = 0.085):
        self.world, self.agent = world, agent
        self.gripper_opening = gripper_opening
        self._hand = f"hand{agent}"
        self._last: float | None = None

    def __call__(self, T_base_tcp: np.ndarray, q: np.ndarray) -> None:
        now = time.monotonic()
        elapsed = 0.0 if self._last is None else min(now - self._last, MAX_CATCH_UP_S)
        T_world = self.world.T_world_base[self.agent] @ T_base_tcp
        steps = int(elapsed / self.world.model.opt.timestep)
        if steps > 0:
            self.world.step(steps * self.world.model.opt.timestep,
                            on_step=lambda t: self.world.set_mocap(self._hand, T_world))
            self._last = now - (elapsed - steps * self.world.model.opt.timestep)  # keep the remainder
        elif self._last is None:
            self._last = now
        self.world.set_mocap(self._hand, T_world)
        self.world.pose_arm(self.agent, q, self.gripper_opening)
