"""TDA and G-TDA (paper, Section V-A) on observations where the right pull is known by construction.

One agent whose base frame is turned and moved in the world (so a frame mix-up shows), a box 1.2 m in
front of it and to its left, its rope lying from the box towards the base, and a target on the other
side: the object-to-target direction in the agent's base frame is worked out here, from the scene as
built, not from the policy.
"""

import numpy as np
import pytest

from app.core.settings import Settings
from app.perception.state import AgentView
from app.policy.base import AgentObservation, Observation
from app.policy.tda import GoalDirectedTensionDriven, TensionDriven

SETTINGS = Settings()
YAW, ORIGIN = 2.0, (3.0, -1.0)  # the agent's base in the world
BOX_BASE, TARGET_BASE = np.array([1.1, 0.5]), np.array([0.1, -0.2])
DIRECTION_BASE = (TARGET_BASE - BOX_BASE) / np.linalg.norm(TARGET_BASE - BOX_BASE)
ROPE_BASE = np.linspace([1.1, 0.5, 0.0], [0.3, 0.15, 0.0], 60)  # on the floor, box to free end


def T_world_base(yaw=YAW, origin=ORIGIN) -> np.ndarray:
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = origin
    return T


def to_world(T, xy) -> np.ndarray:
    return (T @ np.array([xy[0], xy[1], 0.0, 1.0]))[:2]


def agent(T, rope=ROPE_BASE, box_base=BOX_BASE) -> AgentObservation:
    view = AgentView(np.array([*box_base, 0.08]), 50, np.asarray(rope, dtype=float), len(rope) > 0)
    return AgentObservation(view, T, SETTINGS.workspace)


def observation() -> Observation:
    T = T_world_base()
    return Observation([agent(T)], to_world(T, BOX_BASE), to_world(T, TARGET_BASE))


def policy(cls):
    return cls(SETTINGS.grasp_height, SETTINGS.pull_height, SETTINGS.reach_margin)


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def off_line(p_xy, through, direction) -> float:
    """Distance of p from the line through `through` along unit `direction` (2D)."""
    d = np.asarray(p_xy, dtype=float) - through
    return abs(d[0] * direction[1] - d[1] * direction[0])


@pytest.mark.parametrize("cls", [TensionDriven, GoalDirectedTensionDriven])
def test_the_grasp_is_the_rope_point_furthest_out_within_reach_and_lifted_to_the_pull_height(cls):
    action = policy(cls).decide(observation())
    assert action.agent == 0
    radius = np.linalg.norm(ROPE_BASE[:, :2], axis=1)
    limit = SETTINGS.workspace.horizontal_reach(SETTINGS.grasp_height) - SETTINGS.reach_margin
    expected = ROPE_BASE[np.argmax(np.where(radius <= limit, radius, -1.0))]
    np.testing.assert_allclose(action.grasp, [expected[0], expected[1], SETTINGS.grasp_height])
    np.testing.assert_allclose(action.pull_path[0], [expected[0], expected[1], SETTINGS.pull_height])
    for p in action.pull_path:
        assert SETTINGS.workspace.contains(p)


def test_tda_pulls_along_the_object_to_target_direction():
    action = policy(TensionDriven).decide(observation())
    assert len(action.pull_path) == 2  # lift, then pull
    pull = action.pull_path[1] - action.pull_path[0]
    assert pull[2] == pytest.approx(0.0)
    assert unit(pull[:2]) @ DIRECTION_BASE == pytest.approx(1.0, abs=1e-9), (unit(pull[:2]), DIRECTION_BASE)
    assert np.linalg.norm(pull) > 0.1


def test_g_tda_moves_the_rope_onto_the_object_to_target_line_then_pulls_along_it_towards_the_target():
    action = policy(GoalDirectedTensionDriven).decide(observation())
    assert len(action.pull_path) == 3  # lift, onto the line, pull
    lifted, on_line, end = action.pull_path
    # The lifted rope starts off the line through the box along box -> target; the second waypoint is on
    # it, reached by a move across the line (perpendicular to it).
    assert off_line(lifted[:2], BOX_BASE, DIRECTION_BASE) > 0.05
    assert off_line(on_line[:2], BOX_BASE, DIRECTION_BASE) < 1e-3
    assert abs(unit((on_line - lifted)[:2]) @ DIRECTION_BASE) < 0.01
    # Then along the line, the way the target lies from the box: the rope pulls the box to the target.
    pull = end - on_line
    assert unit(pull[:2]) @ DIRECTION_BASE == pytest.approx(1.0, abs=1e-6), (unit(pull[:2]), DIRECTION_BASE)
    assert off_line(end[:2], BOX_BASE, DIRECTION_BASE) < 1e-3
    assert np.linalg.norm(pull) > 0.3  # up to where the workspace ends
    assert np.linalg.norm(end[:2] - TARGET_BASE) < np.linalg.norm(on_line[:2] - TARGET_BASE)


@pytest.mark.parametrize("cls", [TensionDriven, GoalDirectedTensionDriven])
def test_the_acting_agent_is_the_one_the_box_would_move_towards_the_target_by_pulling(cls):
    # Two agents facing each other across the box; the target lies towards agent 1. Each sees the box
    # and its own rope; only agent 1's pull moves the box towards the target.
    T0, T1 = T_world_base(0.0, (0.0, 0.0)), T_world_base(np.pi, (2.4, 0.0))
    box_world, target_world = np.array([1.2, 0.0]), np.array([1.6, 0.05])
    rope0 = np.linspace([1.2, 0.0, 0.0], [0.3, 0.0, 0.0], 40)  # in each base frame: box 1.2 m ahead
    rope1 = np.linspace([1.2, 0.0, 0.0], [0.3, 0.0, 0.0], 40)
    agents = [agent(T0, rope0, np.array([1.2, 0.0])), agent(T1, rope1, np.array([1.2, 0.0]))]
    action = policy(cls).decide(Observation(agents, box_world, target_world))
    assert action.agent == 1
    # Agent 1's frame is turned by pi: the world's +x (box -> target, mostly) is its -x.
    pull = action.pull_path[-1] - action.pull_path[-2]
    expected = unit([-(target_world - box_world)[0], -(target_world - box_world)[1]])
    assert unit(pull[:2]) @ expected == pytest.approx(1.0, abs=1e-6)


def test_no_action_without_a_box_or_a_reachable_rope():
    obs = observation()
    assert policy(GoalDirectedTensionDriven).decide(Observation(obs.agents, None, obs.target_world)) is None
    far_rope = agent(T_world_base(), rope=np.linspace([1.1, 0.5, 0.0], [0.9, 0.45, 0.0], 10))
    assert policy(GoalDirectedTensionDriven).decide(Observation([far_rope], obs.box_world, obs.target_world)) is None
    at_target = Observation(obs.agents, obs.target_world.copy(), obs.target_world)
    assert policy(TensionDriven).decide(at_target) is None


def facing(base_world, box_world):
    """An agent's base pose at `base_world`, its +x towards the box."""
    d = np.asarray(box_world, dtype=float) - base_world
    return T_world_base(float(np.arctan2(d[1], d[0])), base_world)


@pytest.mark.parametrize("cls", [TensionDriven, GoalDirectedTensionDriven])
def test_the_acting_agent_is_the_best_aligned_whatever_its_distance_and_place_in_the_list(cls):
    # Box -> target is the world's +x. Around the box: A 3 m away at cos 0.8 from it, B 1.2 m away at
    # cos 0.95, C 0.5 m away at cos 0.9; D first in the list sees no rope. B is the best aligned; a choice
    # by unnormalised alignment, by list position or by a wrong box-to-base vector picks another.
    box, target = np.array([-2.0, 0.0]), np.array([-1.0, 0.0])
    agents = [agent(facing(box + [0.0, -1.0], box), rope=np.zeros((0, 3)), box_base=np.array([1.0, 0.0]))]
    for distance, cos in ((3.0, 0.8), (1.2, 0.95), (0.5, 0.9)):
        base = box + distance * np.array([cos, np.sqrt(1 - cos**2)])
        rope = np.linspace([distance, 0.0, 0.0], [0.3, 0.0, 0.0], 40)  # from the box towards the base
        agents.append(agent(facing(base, box), rope=rope, box_base=np.array([distance, 0.0])))
    action = policy(cls).decide(Observation(agents, box, target))
    assert action.agent == 2


def test_a_single_rope_point_within_reach_is_grasped():
    obs = observation()
    one = agent(T_world_base(), rope=np.array([[0.5, 0.2, 0.0]]))
    action = policy(TensionDriven).decide(Observation([one], obs.box_world, obs.target_world))
    np.testing.assert_allclose(action.grasp, [0.5, 0.2, SETTINGS.grasp_height])


def test_the_grasp_is_the_furthest_rope_point_by_horizontal_distance():
    # Rope seen on uneven ground: the point furthest out horizontally (index 3, 0.72 m, mostly along y)
    # is neither the one with the largest x, nor the furthest counting height, nor among the first two.
    limit = SETTINGS.workspace.horizontal_reach(SETTINGS.grasp_height) - SETTINGS.reach_margin
    assert limit > 0.73
    rope = np.array([[0.5, 0.1, 0.0], [0.55, 0.0, 0.0], [0.3, 0.4, -0.6], [0.3, 0.6545, -0.3],
                     [0.62, 0.1, 0.0], [0.4, 0.3, 0.0]])
    obs = observation()
    action = policy(TensionDriven).decide(Observation([agent(T_world_base(), rope=rope)], obs.box_world,
                                                      obs.target_world))
    np.testing.assert_allclose(action.grasp, [0.3, 0.6545, SETTINGS.grasp_height])
