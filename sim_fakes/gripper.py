"""A two-finger gripper in the MuJoCo world: closing on a rope link ties it to the hand.

The tie is an equality `connect` (declared inactive for every hand/link pair in the model), switched
on with anchors at the current contact point so that nothing jumps. Closing on no rope is a failed
grasp, as on the real robot.
"""

from __future__ import annotations

from app.hardware.interfaces import Gripper
from sim_fakes.arm import FakeArm
from sim_fakes.world import SimWorld

GRASP_TOLERANCE = 0.02  # rope axis within this of the fingers' centre (m): 2F-85 fingers span more
FINGER_TIME = 0.3  # seconds to open or close
OPEN_WIDTH = 0.085
CLOSED_WIDTH = 0.016  # closed on a 16 mm rope


class FakeGripper(Gripper):
    def __init__(self, world: SimWorld, arm: FakeArm):
        self.world = world
        self.arm = arm
        self.agent = arm.agent
        self.held: int | None = None  # equality id while holding a rope link

    def _animate(self, width: float) -> None:
        self.arm.gripper_opening = width
        self.world.pose_arm(self.agent, self.arm.q, width)
        self.world.step(FINGER_TIME)

    def close(self) -> bool:
        self._animate(CLOSED_WIDTH)
        if self.held is None:
            tcp = self.world.data.xpos[self.world.model.body(f"hand{self.agent}").id]
            dist, rope, link, along = self.world.nearest_rope_link(tcp)
            if dist <= GRASP_TOLERANCE:
                self.held = self.world.tie(f"grasp{self.agent}_{rope}_{link}", f"hand{self.agent}", rope, link, along)
        return self.held is not None

    def open(self) -> None:
        if self.held is not None:
            self.world.untie(self.held)
            self.held = None
        self._animate(OPEN_WIDTH)

    def is_grasping(self) -> bool:
        return self.held is not None
