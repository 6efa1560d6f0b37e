"""A two-finger gripper in the MuJoCo world: closing on a rope link ties it to the hand.

The tie is an equality `connect` (declared inactive for every hand/link pair in the model), switched
on with anchors at the current contact point so that nothing jumps. Closing on no rope is a failed
grasp, as on the real robot.
"""

from __future__ import annotations

import numpy as np

from app.hardware.interfaces import Gripper
from sim_fakes.arm import FakeArm
from sim_fakes.world import ROPE_LINK_LENGTH, SimWorld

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
        if self.held is not None:
            return True
        m, d = self.world.model, self.world.data
        hand = m.body(f"hand{self.agent}").id
        p_tcp = d.xpos[hand]
        best = None
        for rope, links in enumerate(self.world.rope_links):
            for k, body in enumerate(links):
                R, origin = d.xmat[body].reshape(3, 3), d.xpos[body]
                s = np.clip((p_tcp - origin) @ R[:, 0], 0.0, ROPE_LINK_LENGTH)
                closest = origin + s * R[:, 0]
                dist = float(np.linalg.norm(p_tcp - closest))
                if dist <= GRASP_TOLERANCE and (best is None or dist < best[0]):
                    best = (dist, rope, k, closest, s)
        if best is None:
            return False
        _, rope, k, closest, s = best
        eq = m.equality(f"grasp{self.agent}_{rope}_{k}").id
        R_hand = d.xmat[hand].reshape(3, 3)
        m.eq_data[eq, 0:3] = R_hand.T @ (closest - p_tcp)  # anchor on the hand, in its frame
        m.eq_data[eq, 3:6] = [s, 0.0, 0.0]  # the same point on the link, in the link's frame
        d.eq_active[eq] = 1
        self.held = eq
        return True

    def open(self) -> None:
        if self.held is not None:
            self.world.data.eq_active[self.held] = 0
            self.held = None
        self._animate(OPEN_WIDTH)

    def is_grasping(self) -> bool:
        return self.held is not None
