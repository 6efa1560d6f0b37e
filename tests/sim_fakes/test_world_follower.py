"""The world-following rig's grasps (sim_fakes/world_follower.py, WorldGripper): the real Robotiq client on
the emulated URCap, its fingers in the MuJoCo world, holding a rope by the fake gripper's physics
(sim_fakes/grasp.py). Each case is read on the world's own state (its grasp constraints) and on the
emulated gripper's fingers, as the controller emulator reports them."""

import time
from contextlib import contextmanager
from dataclasses import replace

import numpy as np
import pytest

from app.core.errors import UserError
from app.hardware.ur5e.arm import open_ur5e_agent
from app.rig.devices import open_episode
from app.rig.rig import AgentSpec, RigRequest, motion_guard
from sim_fakes.grasp import OPEN_WIDTH, rope_between_fingers
from sim_fakes.scenario import draw_scenario
from sim_fakes.ur_controller_process import EmulatorProcess
from sim_fakes.world import ROPE_LINK_LENGTH, SimWorld
from sim_fakes.world_follower import WorldFollower, WorldGripper, rope_stop_position

pytestmark = pytest.mark.hang_guard(120)  # a hung ur-rtde call ends the test with its stacks

SEED = 5
OPEN, CLOSED = 0, 255  # the 2F-85's finger positions


@pytest.fixture
def robot():
    with EmulatorProcess(robotiq=True) as emu:  # a free loopback address
        yield emu


@contextmanager
def world_gripper(robot, settings, world: SimWorld, miss_rate: float = 0.0):
    """A WorldGripper on the emulator, its world following the emulated arm as the rig assembles it."""
    arm, robotiq = open_ur5e_agent(robot.host, motion_guard(settings))
    try:
        follower = WorldFollower(world, 0)
        follower(arm.tcp_pose(), arm.joint_positions())
        yield WorldGripper(robotiq, world, 0, follower, miss_rate=miss_rate)
    finally:
        robotiq.disconnect()
        arm.close()


def rope_direction(world: SimWorld, link: int) -> np.ndarray:
    """The rope's direction on the floor along `link` (towards the free end)."""
    axis = world.data.xmat[world.rope_links[0][link]].reshape(3, 3)[:, 0]
    return np.array([axis[0], axis[1], 0.0]) / np.linalg.norm(axis[:2])


def fingers_at(world: SimWorld, point: np.ndarray, x_axis: np.ndarray) -> None:
    """The hand's TCP at `point` (world), the tool pointing down, its x axis (across the closing
    axis) along `x_axis`: a rope running along x lies across the gap between the fingers."""
    z = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_axis, np.cross(z, x_axis), z])
    T[:3, 3] = point
    world.set_mocap("hand0", T)


def on_the_rope(world: SimWorld, link: int) -> np.ndarray:
    """The rope's axis halfway along `link`."""
    body = world.rope_links[0][link]
    return world.data.xpos[body] + 0.5 * ROPE_LINK_LENGTH * world.data.xmat[body].reshape(3, 3)[:, 0]


def hand_ties(world: SimWorld) -> int:
    """How many of hand0's grasp constraints are on."""
    m = world.model
    return sum(int(world.data.eq_active[e]) for e in range(m.neq) if m.equality(e).name.startswith("grasp0_"))


def fingers_settle(robot, position: int, timeout: float = 3.0) -> int:
    """The emulated fingers' position once they reach `position` (or where they are at the timeout)."""
    end = time.monotonic() + timeout
    while (now := robot.state()["gripper_position"]) != position and time.monotonic() < end:
        time.sleep(0.02)
    return now


def test_fingers_that_enclose_the_rope_hold_it_and_fingers_beside_it_hold_nothing(robot, settings):
    world = SimWorld(draw_scenario(SEED, 1))
    last = len(world.rope_links[0]) - 1
    with world_gripper(robot, settings, world) as gripper:
        assert gripper.close() is False  # up in the air, nothing between the fingers
        assert robot.state()["gripper_position"] == CLOSED and hand_ties(world) == 0
        gripper.open()
        # 1.5 cm past the free end, the hand along the rope: within 2 cm of it, but nothing between the pads.
        along = rope_direction(world, last)
        beyond = world.rope_points(0)[-1] + 0.015 * along
        assert world.nearest_rope_link(beyond)[0] < 0.02
        fingers_at(world, beyond, along)
        assert gripper.close() is False
        assert robot.state()["gripper_position"] == CLOSED and hand_ties(world) == 0
        gripper.open()
        # Right over the rope, but turned so that it runs along the closing axis: under both pads.
        middle, along = on_the_rope(world, last - 2), rope_direction(world, last - 2)
        fingers_at(world, middle, np.cross([0.0, 0.0, 1.0], along))
        assert gripper.close() is False
        assert robot.state()["gripper_position"] == CLOSED and hand_ties(world) == 0
        gripper.open()
        # The rope across the gap: held, the emulated fingers stopped on this world's rope.
        fingers_at(world, middle, along)
        assert gripper.close() is True
        assert gripper.is_grasping()
        assert robot.state()["gripper_position"] == rope_stop_position(world.physics.rope_diameter_m)
        assert hand_ties(world) == 1 and world.data.eq_active[gripper.held]
        gripper.open()
        assert gripper.held is None and hand_ties(world) == 0 and robot.state()["gripper_position"] == OPEN


def test_a_rope_end_pulled_out_of_the_fingers_is_a_lost_grasp_on_the_emulated_gripper(robot, settings):
    scenario = draw_scenario(SEED, 1)
    world = SimWorld(replace(scenario, physics=replace(scenario.physics, box_mass_kg=30.0)))  # ~150 N to drag
    last = len(world.rope_links[0]) - 1
    with world_gripper(robot, settings, world) as gripper:
        start, along = on_the_rope(world, last), rope_direction(world, last)
        fingers_at(world, start, along)
        assert gripper.close() is True
        T = world.body_pose(world.model.body("hand0").id)
        away = along + np.array([0.0, 0.0, 0.3])  # away from the box along the rope, and up

        def pull(t: float) -> None:
            T[:3, 3] = start + 0.5 * (t - t0) * away / np.linalg.norm(away)
            world.set_mocap("hand0", T)

        t0 = world.time
        world.step(5.0, on_step=pull)  # 2.5 m at 0.5 m/s: the slack taken up, then far beyond
        assert gripper.fingers.slipped_m > 0.05  # the rope slid through the fingers
        assert gripper.held is None and hand_ties(world) == 0  # and its end out of them
        assert not gripper.is_grasping()  # the client reads the object lost
        assert fingers_settle(robot, CLOSED) == CLOSED  # the fingers closed on, on nothing
        assert np.linalg.norm(world.box_position()[:2] - scenario.box_xy) < 0.05  # the box stayed


def world_following_rig(robot, settings, shift):
    request = RigRequest(fake=False, robot="ur5e", camera="fake", n_agents=1,
                         agents=(AgentSpec("agent0", robot.host),), shift=shift)
    return open_episode(request, settings, SEED)


def test_grasp_miss_one_makes_every_grasp_of_the_world_following_rig_fail(robot, settings):
    with world_following_rig(robot, settings, (("grasp-miss", 1.0),)) as rig:
        gripper = rig.agents[0].gripper
        world = gripper.world
        for link in range(len(world.rope_links[0]) - 1, len(world.rope_links[0]) - 6, -1):
            fingers_at(world, on_the_rope(world, link), rope_direction(world, link))
            assert gripper.close() is False
            assert rope_between_fingers(world, 0, OPEN_WIDTH) is not None  # the open fingers enclosed it
            assert hand_ties(world) == 0 and robot.state()["gripper_position"] == CLOSED
            gripper.open()


def test_the_world_following_rig_refuses_a_short_pull_in_one_line(robot, settings):
    with pytest.raises(UserError) as caught:
        world_following_rig(robot, settings, (("pull-short-mm", 10.0),))
    message = str(caught.value)
    assert "pull-short-mm" in message and "--fake" in message and "\n" not in message
