"""A two-finger gripper in the MuJoCo world (--fake): it holds a rope only when its fingers enclose it.

The grasp itself (which rope a closing takes, the tie, the slide under a strong pull, the misses) is
sim_fakes/grasp.py's, shared with the world-following rig's gripper; this device moves the fingers
and lets the world's time run while they close and open.
"""

from __future__ import annotations

import mujoco
import numpy as np

from app.hardware.interfaces import Gripper
from sim_fakes.arm import FakeArm
from sim_fakes.grasp import EMPTY_WIDTH, OPEN_WIDTH, FingerHold
from sim_fakes.world import SimWorld

FINGER_TIME = 0.3  # seconds to open or close


class FakeGripper(Gripper):
    """`miss_rate`: the probability that a grasp which would hold fails anyway, drawn from `rng`
    (by default a stream of the scenario's seed and the agent, so runs repeat)."""

    def __init__(self, world: SimWorld, arm: FakeArm, miss_rate: float = 0.0, rng: np.random.Generator | None = None):
        self.world = world
        self.arm = arm
        self.agent = arm.agent
        self.fingers = FingerHold(world, arm.agent, miss_rate, rng)

    @property
    def miss_rate(self) -> float:
        return self.fingers.miss_rate

    @property
    def rng(self) -> np.random.Generator:
        return self.fingers.rng

    @property
    def held(self) -> int | None:
        """The equality id while holding a rope link."""
        return self.fingers.held

    @held.setter
    def held(self, eq: int | None) -> None:  # the rehearsal puts a saved grasp back
        self.fingers.held = eq

    @property
    def slipped_m(self) -> float:
        """How far the held rope has slid through the fingers."""
        return self.fingers.slipped_m

    def _animate(self, width: float) -> None:
        self.arm.gripper_opening = width
        self.world.pose_arm(self.agent, self.arm.q, width)
        self.world.step(FINGER_TIME)

    def close(self) -> bool:
        if self.held is not None:
            return True
        # The fingers where the arm put them: an instant (empty-handed) move poses the mocap bodies
        # without a physics step.
        mujoco.mj_kinematics(self.world.model, self.world.data)
        grip = self.fingers.closing_on(self.arm.gripper_opening)
        self._animate(self.world.physics.rope_diameter_m if grip is not None else EMPTY_WIDTH)
        if grip is not None:
            self.fingers.hold(grip)
        return self.held is not None

    def open(self) -> None:
        self.fingers.release()
        self._animate(OPEN_WIDTH)

    def is_grasping(self) -> bool:
        return self.held is not None
