"""Make the MuJoCo world follow an arm that moves elsewhere (a UR5eArm talking to the emulator).

For `--robot ur5e --camera fake`: the arm is driven through ur-rtde against the controller emulator
(another process), while the simulated camera, ropes and box live in this process's SimWorld. Set
`arm.on_poll = WorldFollower(world, agent)`: at every poll of a move it puts the agent's hand where
the arm's TCP is and advances physics by the wall time that passed, so ropes held by the hand are
pulled along at the arm's real speed. WorldGripper lets the world decide the grasps of the real
Robotiq client, by the fake gripper's physics (sim_fakes/grasp.py); FollowingClock keeps wall time;
WorldTimeline says which rig time each moment of the world's time stands for (the simulated human
acts in world time). sim_fakes/rig.py assembles them.
"""

from __future__ import annotations

import bisect
import time

import mujoco
import numpy as np

from app.hardware.interfaces import Clock, Gripper
from app.hardware.robotiq import RobotiqGripper
from sim_fakes.grasp import EMPTY_WIDTH, OPEN_WIDTH, FingerHold
from sim_fakes.ur_controller import SIM_OBJECT
from sim_fakes.world import SimWorld

MAX_CATCH_UP_S = 0.1  # after a stall, do not simulate a burst: the hand would jump through the rope


class WorldTimeline:
    """Rig time (FollowingClock's, wall time since `t0`) of each moment of the world's simulated time.

    The world advances in chunks: a follower's poll simulates the wall time that passed since the
    last one (at most MAX_CATCH_UP_S), a clock's sleep simulates its span at once and then waits it
    out; between chunks (a grasp, a decision) the world stands still. Each chunk is anchored where it
    starts, and world time inside it runs at wall speed.
    """

    def __init__(self):
        self.t0 = time.monotonic()
        self._world: list[float] = []  # world time at the start of each chunk
        self._rig: list[float] = []  # rig time it stands for

    def now(self) -> float:
        return time.monotonic() - self.t0

    def anchor(self, world_time: float, wall: float) -> None:
        """A chunk from `world_time` stands for wall time (time.monotonic()) `wall` on."""
        self._world.append(world_time)
        self._rig.append(wall - self.t0)

    def rig_time(self, world_time: float) -> float:
        k = bisect.bisect_right(self._world, world_time) - 1
        if k < 0:
            return world_time - (self._world[0] if self._world else 0.0) + (self._rig[0] if self._rig else 0.0)
        return self._rig[k] + (world_time - self._world[k])


class WorldFollower:
    def __init__(self, world: SimWorld, agent: int, gripper_opening: float = OPEN_WIDTH,
                 timeline: WorldTimeline | None = None):
        self.world, self.agent = world, agent
        self.gripper_opening = gripper_opening
        self.timeline = timeline
        self._hand = f"hand{agent}"
        self._last: float | None = None
        self.q: np.ndarray | None = None  # the arm's joints at the last poll

    def __call__(self, T_base_tcp: np.ndarray, q: np.ndarray) -> None:
        now = time.monotonic()
        elapsed = 0.0 if self._last is None else min(now - self._last, MAX_CATCH_UP_S)
        T_world = self.world.T_world_base[self.agent] @ T_base_tcp
        steps = int(elapsed / self.world.model.opt.timestep)
        if steps > 0:
            if self.timeline is not None:
                self.timeline.anchor(self.world.time, now - elapsed)
            self.world.step(steps * self.world.model.opt.timestep,
                            on_step=lambda t: self.world.set_mocap(self._hand, T_world))
            self._last = now - (elapsed - steps * self.world.model.opt.timestep)  # keep the remainder
        elif self._last is None:
            self._last = now
        self.world.set_mocap(self._hand, T_world)
        self.q = np.asarray(q, dtype=float)
        self.world.pose_arm(self.agent, self.q, self.gripper_opening)


class FollowingClock(Clock):
    """Wall time, as on the real rig (the arms move in real time); a wait also advances the world,
    so ropes settle while the application waits."""

    def __init__(self, world: SimWorld, timeline: WorldTimeline | None = None):
        self.world = world
        self.timeline = timeline or WorldTimeline()

    def now(self) -> float:
        return self.timeline.now()

    def sleep(self, seconds: float) -> None:
        if seconds <= 0:
            return
        start = time.monotonic()
        end = start + seconds
        self.timeline.anchor(self.world.time, start)
        self.world.step(seconds)
        time.sleep(max(0.0, end - time.monotonic()))


def rope_stop_position(rope_diameter_m: float) -> int:
    """Where the 2F-85's fingers stop on a rope this thick: 0 open .. 255 closed over the 85 mm stroke."""
    return round(255 * (1 - rope_diameter_m / OPEN_WIDTH))


class WorldGripper(Gripper):
    """The real Robotiq client on the emulated URCap, its fingers in the MuJoCo world.

    The grasp is the fake gripper's (sim_fakes/grasp.py, FingerHold): before closing, the world says
    which rope the fingers enclose, less the misses (`miss_rate`, the same stream per scenario seed
    and agent); the emulated gripper is told where its fingers meet that rope (ur_controller.SIM_OBJECT),
    and the grasp counts when the client reads OBJ 2 back. The held rope slides through the fingers
    under a pull over HOLD_FORCE_N; when its end slides out the emulated gripper is told that its
    object is gone, so its fingers close on and the client reads the grasp lost.
    """

    def __init__(self, robotiq: RobotiqGripper, world: SimWorld, agent: int, follower: WorldFollower,
                 miss_rate: float = 0.0, rng: np.random.Generator | None = None):
        self.robotiq, self.world, self.agent, self.follower = robotiq, world, agent, follower
        self.fingers = FingerHold(world, agent, miss_rate, rng, on_lost=self._rope_lost)

    @property
    def held(self) -> int | None:
        """The equality id while the world's hand holds a rope link."""
        return self.fingers.held

    def close(self) -> bool:
        grip = None
        if self.held is None:
            mujoco.mj_kinematics(self.world.model, self.world.data)  # the hand where the arm put it
            grip = self.fingers.closing_on(self.follower.gripper_opening)
        on_rope = grip is not None or self.held is not None
        stop = rope_stop_position(self.world.physics.rope_diameter_m)
        self.robotiq.client.set(**{SIM_OBJECT: stop if on_rope else -1})
        grasped = self.robotiq.close()
        self._show(self.world.physics.rope_diameter_m if grasped else EMPTY_WIDTH)
        if grasped and grip is not None:
            self.fingers.hold(grip)
        return grasped

    def open(self) -> None:
        self.fingers.release()
        self.robotiq.open()
        self._show(OPEN_WIDTH)

    def is_grasping(self) -> bool:
        return self.robotiq.is_grasping()

    def disconnect(self) -> None:
        self.robotiq.disconnect()

    def _rope_lost(self) -> None:
        self.robotiq.client.set(**{SIM_OBJECT: -1})

    def _show(self, width: float) -> None:
        self.follower.gripper_opening = width
        if self.follower.q is not None:
            self.world.pose_arm(self.agent, self.follower.q, width)
