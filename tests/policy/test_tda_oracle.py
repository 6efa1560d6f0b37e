"""tda-oracle and g-tda-oracle: the observation they decide on, made from the simulator's truth.

The truth here is recorded: the two readings the oracle takes from sim_fakes.world (the box centre and
each rope's polyline), as plain arrays, so the expected observation is worked out by hand.
tests/evaluation/test_eval.py runs the oracle on the live fake world.
"""

import itertools

import numpy as np
import pytest

from app.core.settings import Settings
from app.perception.state import AgentView
from app.policy.base import AgentObservation, Observation
from app.policy.tda import OracleGoalDirectedTensionDriven, OracleTensionDriven, TensionDriven, true_observation

SETTINGS = Settings()
SPACING = 0.01  # m: the oracle's resampling, stated here, not read from app.policy.tda
ON_FLOOR = 0.03  # m: rope higher than this is off the floor


class RecordedTruth:
    """The simulator's readings the oracle uses: the box centre and each rope's points, in the world."""

    def __init__(self, box, ropes):
        self.box, self.ropes = np.asarray(box, dtype=float), [np.asarray(r, dtype=float) for r in ropes]

    def box_position(self):
        return self.box.copy()

    def rope_points(self, rope):
        return self.ropes[rope].copy()


def T_world_base(yaw, origin):
    T = np.eye(4)
    T[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    T[:2, 3] = origin
    return T


def at_length(polyline, s):
    """The point `s` metres along a polyline, walking its segments."""
    for a, b in itertools.pairwise(polyline):
        length = np.linalg.norm(b - a)
        if s <= length + 1e-12:
            return a + (b - a) * (s / length)
        s -= length
    raise ValueError("beyond the end")


BOX = np.array([1.0, 0.5, 0.08])
# Rope 0: 0.3 m and 0.4 m on the floor, then 0.28 m rising at 45 degrees towards the gripper.
ROPE_0 = np.array([[1.0, 0.5, 0.0], [1.3, 0.5, 0.0], [1.3, 0.9, 0.0], [1.3, 1.1, 0.2]])
ROPE_1 = np.array([[1.0, 0.5, 0.0], [1.0, 0.0, 0.0]])  # 0.5 m on the floor: a whole number of spacings
POSES = [T_world_base(2.0, (3.0, -1.0)), T_world_base(np.pi / 2, (0.5, -1.5))]


def perceived(poses, box_base=None):
    """What the cameras gave: a wrong box and no rope, which the oracle replaces."""
    view = AgentView(box_base, 7, np.zeros((0, 3)), False)
    return [AgentObservation(view, T, SETTINGS.workspace) for T in poses]


def test_true_observation_takes_the_true_box_and_each_agent_its_own_rope_every_centimetre_on_the_floor():
    obs = Observation(perceived(POSES, np.array([9.0, 9.0, 9.0])), np.array([5.0, 5.0]), np.array([0.0, 0.0]))
    truth = true_observation(obs, RecordedTruth(BOX, [ROPE_0, ROPE_1]))
    assert truth.box_world.shape == (2,)
    np.testing.assert_allclose(truth.box_world, BOX[:2])
    np.testing.assert_allclose(truth.target_world, obs.target_world)
    assert len(truth.agents) == 2
    for agent, T, rope in zip(truth.agents, POSES, [ROPE_0, ROPE_1]):
        T_base_world = np.linalg.inv(T)
        np.testing.assert_allclose(agent.view.box_base, (T_base_world @ np.append(BOX, 1.0))[:3], atol=1e-12)
        assert agent.view.box_pixels == 7
        length = np.sum(np.linalg.norm(np.diff(rope, axis=0), axis=1))
        along = [at_length(rope, k * SPACING) for k in range(int(round(length / SPACING, 6)) + 1)]
        world = np.array([p for p in along if p[2] < ON_FLOOR])
        expected = (T_base_world[:3, :3] @ world.T).T + T_base_world[:3, 3]
        np.testing.assert_allclose(agent.view.rope_points_base, expected, atol=1e-9)
        assert agent.view.rope_visible
    # Rope 0: 0.7 m flat (71 points) and 4 more up to 3 cm on the slope; rope 1: 51, its free end included.
    assert [len(a.view.rope_points_base) for a in truth.agents] == [75, 51]


@pytest.mark.parametrize(("low", "points"), [(0.1, 0), (0.025, 1)], ids=["all-lifted", "one-on-the-floor"])
def test_a_rope_off_the_floor_is_not_visible_to_the_oracle(low, points):
    rope = np.array([[1.0, 0.5, low], [1.0, 0.5, 0.5]])  # hanging straight down from the gripper
    obs = Observation(perceived(POSES[:1]), None, np.array([0.0, 0.0]))
    view = true_observation(obs, RecordedTruth(BOX, [rope])).agents[0].view
    assert len(view.rope_points_base) == points
    assert view.rope_visible == (points > 0)


@pytest.mark.parametrize(("cls", "waypoints"), [(OracleTensionDriven, 2), (OracleGoalDirectedTensionDriven, 3)])
def test_the_oracles_act_on_the_truth_where_the_cameras_see_nothing(cls, waypoints):
    # Agent 0 stands at the world origin facing +x; the true box is 1.0 m ahead, its rope lies towards the
    # base, the target between them. The cameras saw neither box nor rope: TDA does nothing.
    poses = [T_world_base(0.0, (0.0, 0.0))]
    truth = RecordedTruth([1.0, 0.0, 0.08], [np.array([[1.0, 0.0, 0.0], [0.3, 0.0, 0.0]])])
    obs = Observation(perceived(poses), None, np.array([0.4, 0.0]))
    args = (SETTINGS.grasp_height, SETTINGS.pull_height, SETTINGS.reach_margin)
    assert TensionDriven(*args).decide(obs) is None
    oracle = cls(*args)
    with pytest.raises(ValueError, match="fake world"):
        oracle.begin_episode(None)
    oracle.begin_episode(truth)
    action = oracle.decide(obs)
    assert action.agent == 0 and len(action.pull_path) == waypoints
    limit = SETTINGS.workspace.horizontal_reach(SETTINGS.grasp_height) - SETTINGS.reach_margin
    assert action.grasp[0] == pytest.approx(np.floor(limit / SPACING) * SPACING, abs=1e-9)  # furthest point
    assert action.pull_path[-1][0] < action.pull_path[0][0] - 0.1  # towards the base, as the target lies
