"""Ropes in the MuJoCo world touch what they lie against: the box pushes them, they lie over each
other, they catch on a robot's base; fingers hold a rope only when they enclose it."""

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from app.core.settings import Settings
from app.hardware.motion_guard import MotionGuard
from sim_fakes.arm import FakeArm
from sim_fakes.grasp import HOLD_FORCE_N, rope_between_fingers
from sim_fakes.gripper import FakeGripper
from sim_fakes.physics import NOMINAL
from sim_fakes.scenario import AgentPlacement, Scenario
from sim_fakes.world import ROPE_LINK_LENGTH, SimWorld
from tests.conftest import tool_down

BOX_SIZE = (0.12, 0.15, 0.08)  # depth (x), width (y), height


def _scenario(agents, rope_lengths, rope_ends, physics=NOMINAL, box_xy=(0.0, 0.0)) -> Scenario:
    return Scenario(seed=1, agents=tuple(agents), box_size=BOX_SIZE, box_xy=box_xy, rope_lengths=tuple(rope_lengths),
                    rope_end_xy=tuple(rope_ends), target_xy=(1.0, 0.0), physics=physics)


def _axis_points(world: SimWorld, rope: int, spacing: float = 0.01, first_link: int = 0) -> np.ndarray:
    """Points along the rope's axis from `first_link` on, every `spacing` m."""
    s = np.arange(0.0, ROPE_LINK_LENGTH + 1e-9, spacing)
    ids = world.rope_links[rope][first_link:]
    origins, axes = world.data.xpos[ids], world.data.xmat[ids].reshape(-1, 3, 3)[:, :, 0]
    return (origins[:, None, :] + s[None, :, None] * axes[:, None, :]).reshape(-1, 3)


def _in_box(world: SimWorld, points: np.ndarray, margin: float) -> np.ndarray:
    """Which points lie inside the box, shrunk by `margin` on every side."""
    T = world.body_pose(world.box_body)
    local = (points - T[:3, 3]) @ T[:3, :3]
    half = np.array(world.scenario.box_size) / 2 - margin
    return np.all(np.abs(local) < half, axis=1)


def _drive_box(world: SimWorld, speed: float, seconds: float) -> None:
    """Push the box along +x at about `speed` (a velocity servo on an applied force)."""
    mass = world.model.body_subtreemass[world.box_body]

    def push(_t):
        v = world.data.cvel[world.box_body][3]
        force = mass * 9.81 * world.physics.box_floor_friction + 20.0 * (speed - v)
        world.data.xfrc_applied[world.box_body, 0] = np.clip(force, 0.0, 30.0)

    world.actors.append(push)
    for _ in range(int(seconds / 0.1)):
        world.step(0.1)
        yield
    world.actors.remove(push)
    world.data.xfrc_applied[world.box_body] = 0.0


def test_a_rope_across_the_box_path_is_pushed_not_passed_through():
    # Rope 1 leaves the box's -y side and lies in a bow across the corridor ahead of the box (+x).
    scenario = _scenario([AgentPlacement(3.0, 0.0, np.pi), AgentPlacement(1.0, -2.5, np.pi / 2)],
                         [2.8, 1.5], [(2.5, 0.0), (1.0, -0.5)])
    world = SimWorld(scenario)
    ahead = _axis_points(world, 1, first_link=1)  # the first link is the tie, part of the box
    half_width = BOX_SIZE[1] / 2
    in_path = (ahead[:, 0] > 0.15) & (ahead[:, 0] < 0.45) & (np.abs(ahead[:, 1]) < half_width - 0.01)
    assert in_path.sum() > 10  # the set-up: the rope lies where the box will go
    start = world.box_position()
    for _ in _drive_box(world, 0.2, 3.0):
        assert not _in_box(world, _axis_points(world, 1, first_link=1), margin=0.004).any()
    assert world.box_position()[0] - start[0] > 0.4  # the box went on, through where the rope lay
    pushed = _axis_points(world, 1, first_link=1)[in_path]
    assert np.median(pushed[:, 0] - ahead[in_path, 0]) > 0.1  # and carried it ahead of itself


def _drag(world: SimWorld, rope: int, link: int, path: list[np.ndarray], speed: float, check) -> None:
    """The simulated human's hand takes the rope's link and drags it through the waypoints."""
    T = np.eye(4)
    T[:3, 3] = world.data.xpos[world.rope_links[rope][link]]
    world.set_mocap("human_hand", T)
    world.step(0.01)
    world.tie(f"human_{rope}_{link}", "human_hand", rope, link, 0.0)
    here = T[:3, 3].copy()
    for goal in path:
        goal = np.asarray(goal, dtype=float)
        n = max(1, int(np.linalg.norm(goal - here) / (speed * 0.05)))
        for k in range(1, n + 1):
            T[:3, 3] = here + (goal - here) * k / n
            world.set_mocap("human_hand", T)
            world.step(0.05)
            check()
        here = goal


def _closest_distance(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.min(np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)))


def test_crossed_ropes_do_not_pass_through_each_other():
    # Two ropes leave the box towards agents 120 degrees apart; rope 0 is dragged over rope 1.
    angle = np.radians(120.0)
    far = np.array([np.cos(angle), np.sin(angle)])
    scenario = _scenario([AgentPlacement(3.0, 0.0, np.pi), AgentPlacement(*(3.0 * far), angle + np.pi)],
                         [2.7, 2.7], [(2.5, 0.0), tuple(2.5 * far)])
    world = SimWorld(scenario, with_human=True)
    diameter = scenario.physics.rope_diameter_m
    gaps = []

    def check():
        gaps.append(_closest_distance(_axis_points(world, 0)[20:], _axis_points(world, 1)[20:]))

    # Link 8 of rope 0 (about 1.2 m out) dragged along the floor across rope 1's line and beyond it.
    start = world.data.xpos[world.rope_links[0][8]].copy()
    across = 1.6 * far
    r = scenario.physics.rope_radius_m
    rope1_before = _axis_points(world, 1)
    _drag(world, 0, 8, [[across[0] + 0.5, across[1] + 0.3, r], [across[0] - 0.4, across[1] + 0.3, r]], 0.3, check)
    assert start[1] < 0.1 < across[1] + 0.3  # the set-up: the drag goes from one side of rope 1 to the other
    assert min(gaps) > diameter - 0.004  # the axes never came closer than the ropes' thickness allows
    assert np.max(np.linalg.norm(_axis_points(world, 1) - rope1_before, axis=1)) > 0.05  # rope 1 was pushed


def test_a_rope_pulled_against_a_robot_base_catches_on_it():
    scenario = _scenario([AgentPlacement(3.0, 0.0, np.pi)], [2.9], [(2.55, 0.0)])
    world = SimWorld(scenario, with_human=True)
    radius = world.model.geom_size[world.model.geom("base0").id][0]
    r = scenario.physics.rope_radius_m
    base_xy = np.array([3.0, 0.0])
    deepest = []

    def check():
        p = _axis_points(world, 0)
        low = p[:, 2] < 0.08  # beside the pedestal, not over it
        deepest.append(np.min(np.linalg.norm(p[low, :2] - base_xy, axis=1)))

    last = len(world.rope_links[0]) - 1
    # Round the base's +y side, then away behind it: the straight line from the box to the hand
    # runs through the pedestal, so a taut rope has to wrap round it.
    _drag(world, 0, last, [[2.6, 0.35, 0.03], [3.4, 0.35, 0.03], [3.9, 0.05, 0.03], [4.4, 0.0, 0.03]], 0.25, check)
    assert min(deepest) > radius + r - 0.004  # never inside the pedestal
    assert deepest[-1] < radius + r + 0.01  # and at the end lying against it
    names = {world.model.geom(c.geom[i]).name for c in world.data.contact[:world.data.ncon] for i in (0, 1)}
    assert "base0" in names


@pytest.fixture
def rope_world():
    """One agent 3 m from the box, its rope end 0.3 m ahead of it along its heading and 0.3 m of
    slack; the arm and gripper in the world as a fake rig has them."""
    def make(physics=NOMINAL, miss_rate=0.0):
        settings = Settings()
        world = SimWorld(_scenario([AgentPlacement(3.0, 0.0, np.pi)], [2.6], [(2.7, 0.0)], physics=physics))
        arm = FakeArm(world, 0, MotionGuard.from_settings(settings), settings.retreat_xyz)
        return world, arm, FakeGripper(world, arm, miss_rate=miss_rate), settings
    return make


def _base_point(world: SimWorld, p_world: np.ndarray) -> np.ndarray:
    return (np.linalg.inv(world.T_world_base[0]) @ np.append(p_world, 1.0))[:3]


def _grasp_at(arm, gripper, p_base, settings) -> bool:
    gripper.open()
    arm.move_linear(tool_down(p_base[0], p_base[1], 0.1), 0.25)
    arm.move_linear(tool_down(p_base[0], p_base[1], settings.grasp_height), 0.1)
    return gripper.close()


def test_fingers_on_the_rope_hold_it_and_fingers_beside_it_hold_nothing(rope_world):
    world, arm, gripper, settings = rope_world()
    rope = world.rope_points(0)
    # The rope runs along the base's x axis there, across the fingers' closing axis (the base's y).
    mid = _base_point(world, 0.5 * (rope[-3] + rope[-2]))
    end = _base_point(world, rope[-1])
    toward_box = (_base_point(world, rope[-3]) - end)
    toward_box /= np.linalg.norm(toward_box)
    beyond_end = end - 0.015 * toward_box  # 1.5 cm past the free end: within 2 cm, but nothing between the pads
    assert rope_between_fingers(world, 0, 0.085) is None  # the arm starts away from the rope
    assert not _grasp_at(arm, gripper, beyond_end, settings)
    assert not gripper.is_grasping()
    sideways = mid + np.array([0.0, 0.06, 0.0])  # beside the rope along the closing axis
    assert not _grasp_at(arm, gripper, sideways, settings)
    assert _grasp_at(arm, gripper, mid + np.array([0.0, 0.01, 0.0]), settings)  # off centre, still between
    assert gripper.is_grasping()
    assert arm.gripper_opening == pytest.approx(NOMINAL.rope_diameter_m)


def test_a_rope_along_the_closing_axis_lies_under_the_pads_and_is_not_held(rope_world):
    world, arm, _, settings = rope_world()
    rope = world.rope_points(0)
    p = _base_point(world, 0.5 * (rope[-3] + rope[-2]))
    arm.move_linear(tool_down(p[0], p[1], 0.1), 0.25)
    arm.move_linear(tool_down(p[0], p[1], settings.grasp_height), 0.1)
    assert rope_between_fingers(world, 0, 0.085) is not None  # the rope runs across the closing axis
    # The hand turned about the tool axis until its closing axis (y) runs along the rope: the rope
    # lies under both pads.
    T = world.body_pose(world.model.body("hand0").id)
    grip = rope_between_fingers(world, 0, 0.085)
    along = world.data.xmat[world.rope_links[0][grip.link]].reshape(3, 3)[:, 0]
    y = np.array([along[0], along[1], 0.0]) / np.linalg.norm(along[:2])
    z = T[:3, 2]
    T[:3, :3] = np.column_stack([np.cross(y, z), y, z])
    world.set_mocap("hand0", T)
    mujoco.mj_kinematics(world.model, world.data)
    assert rope_between_fingers(world, 0, 0.085) is None


def test_a_pull_harder_than_the_fingers_hold_slides_the_rope(rope_world):
    heavy = replace(NOMINAL, box_mass_kg=30.0)  # 30 kg at friction 0.5 needs about 150 N
    world, arm, gripper, settings = rope_world(physics=heavy)
    rope = world.rope_points(0)
    grasp = _base_point(world, 0.5 * (rope[-4] + rope[-3]))
    assert _grasp_at(arm, gripper, grasp, settings)
    box = world.box_position()
    arm.move_linear(tool_down(grasp[0], grasp[1], 0.16), settings.pull_speed)
    arm.move_linear(tool_down(0.3, 0.0, 0.16), settings.pull_speed)  # the slack taken up, then beyond
    arm.move_linear(tool_down(0.3, 0.4, 0.16), settings.pull_speed)
    assert gripper.slipped_m > 0.05
    assert np.linalg.norm(world.box_position() - box) < 0.05
    # A pull that the box follows slides nothing.
    world, arm, gripper, settings = rope_world()
    rope = world.rope_points(0)
    grasp = _base_point(world, 0.5 * (rope[-3] + rope[-2]))
    assert _grasp_at(arm, gripper, grasp, settings)
    box = world.box_position()
    arm.move_linear(tool_down(grasp[0], grasp[1], 0.16), settings.pull_speed)
    arm.move_linear(tool_down(0.3, 0.0, 0.16), settings.pull_speed)
    arm.move_linear(tool_down(0.3, 0.4, 0.16), settings.pull_speed)
    assert np.linalg.norm(world.box_position() - box) > 0.1
    assert gripper.slipped_m < 0.01
    assert gripper.is_grasping()
    assert HOLD_FORCE_N > 10.0


def test_miss_rate_one_misses_every_grasp_that_would_hold(rope_world):
    world, arm, gripper, settings = rope_world(miss_rate=1.0)
    rope = world.rope_points(0)
    grasp = _base_point(world, 0.5 * (rope[-3] + rope[-2]))
    assert rope_between_fingers(world, 0, 0.085) is None
    assert not _grasp_at(arm, gripper, grasp, settings)
    assert rope_between_fingers(world, 0, 0.085) is not None  # the rope was between the fingers
    with pytest.raises(ValueError, match="miss_rate"):
        FakeGripper(world, arm, miss_rate=1.5)


def test_misses_are_drawn_from_the_scenario_seed(rope_world):
    world, arm, _, _ = rope_world()
    draws = [FakeGripper(world, arm, miss_rate=0.1).rng.random(20) for _ in range(2)]
    np.testing.assert_array_equal(draws[0], draws[1])
