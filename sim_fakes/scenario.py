"""Random episode configurations for the fake world: agents, box, ropes and target, drawn per seed.

Ranges from the paper (Section V): box depth 0.10-0.15 m, height 0.05-0.10 m, width 0.10-0.20 m;
rope length 2.5-4.0 m. The rest is ours: agents stand around the box, each far enough that its
rope lies with a little slack towards it and its free end inside the arm's reach; the box, the
target and the near part of every rope stay inside every agent's camera view. Ropes only pull, so
the target lies where pulls can bring the box: inside the cone of directions from the box towards
the agents (for one agent, within 15 degrees of it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_fakes.physics import Physics, physics_for_seed

BOX_DEPTH_RANGE = (0.10, 0.15)
BOX_HEIGHT_RANGE = (0.05, 0.10)
BOX_WIDTH_RANGE = (0.10, 0.20)
ROPE_LENGTH_RANGE = (2.5, 4.0)

BOX_DISC_RADIUS = 0.5  # box start, around the scene centre (m)
TARGET_DISTANCE_RANGE = (0.4, 1.2)  # initial box-to-target distance
ROPE_SLACK_RANGE = (0.3, 0.9)  # rope length beyond the straight box-to-rope-end distance
ROPE_END_AHEAD = (0.35, 0.55)  # where the rope's free end lies, ahead of its agent's base
TWO_AGENT_SEPARATION = (np.radians(80.0), np.radians(160.0))  # angle between them, seen from the box
SINGLE_AGENT_CONE = np.radians(15.0)
MIN_TARGET_AGENT_DISTANCE = 1.1  # a target closer than this would sit under the arm
VIEW_HALF_ANGLE = np.radians(36.0)  # safely inside the D455's 87 deg horizontal view
VIEW_RANGE = (0.9, 4.2)  # ground distances the camera sees well


@dataclass(frozen=True)
class AgentPlacement:
    x: float
    y: float
    yaw: float  # heading of the base's x axis in the world (rad)

    def T_world_base(self) -> np.ndarray:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = self.x, self.y
        return T


@dataclass(frozen=True)
class Scenario:
    seed: int
    agents: tuple[AgentPlacement, ...]
    box_size: tuple[float, float, float]  # depth (x), width (y), height (z)
    box_xy: tuple[float, float]
    rope_lengths: tuple[float, ...]
    rope_end_xy: tuple[tuple[float, float], ...]
    target_xy: tuple[float, float]
    physics: Physics  # floor, box and rope (sim_fakes/physics.py), drawn from the seed's own stream


def in_view(agent: AgentPlacement, p: np.ndarray) -> bool:
    d = np.asarray(p) - np.array([agent.x, agent.y])
    heading = np.arctan2(d[1], d[0]) - agent.yaw
    heading = np.arctan2(np.sin(heading), np.cos(heading))
    return abs(heading) < VIEW_HALF_ANGLE and VIEW_RANGE[0] < np.linalg.norm(d) < VIEW_RANGE[1]


def draw_scenario(seed: int, n_agents: int = 2, max_tries: int = 10_000) -> Scenario:
    """Draw a valid goal-reaching configuration; the same seed always gives the same scenario."""
    if n_agents < 1:
        raise ValueError("a scenario needs at least one agent")
    rng = np.random.default_rng(seed)
    for _ in range(max_tries):
        box = _uniform_disc(rng, BOX_DISC_RADIUS)
        ropes = rng.uniform(*ROPE_LENGTH_RANGE, size=n_agents)
        agents, ends = [], []
        for angle, rope in zip(_agent_directions(rng, n_agents), ropes):
            ahead = rng.uniform(*ROPE_END_AHEAD)
            straight = rope - rng.uniform(*ROPE_SLACK_RANGE)  # box to rope end
            u = np.array([np.cos(angle), np.sin(angle)])
            base = box + u * (straight + ahead)
            yaw = float(np.arctan2(-u[1], -u[0]) + rng.uniform(-0.15, 0.15))
            agent = AgentPlacement(float(base[0]), float(base[1]), yaw)
            end = base + agent.T_world_base()[:2, :2] @ np.array([ahead, rng.uniform(-0.12, 0.12)])
            agents.append(agent)
            ends.append((float(end[0]), float(end[1])))
        target = box + _uniform_annulus(rng, *TARGET_DISTANCE_RANGE)
        if not pullable(box, target, agents):
            continue
        if not all(in_view(a, box) and in_view(a, target) for a in agents):
            continue
        if any(np.hypot(target[0] - a.x, target[1] - a.y) < MIN_TARGET_AGENT_DISTANCE for a in agents):
            continue
        size = (
            rng.uniform(*BOX_DEPTH_RANGE),
            rng.uniform(*BOX_WIDTH_RANGE),
            rng.uniform(*BOX_HEIGHT_RANGE),
        )
        return Scenario(
            seed=seed,
            agents=tuple(agents),
            box_size=tuple(float(v) for v in size),
            box_xy=(float(box[0]), float(box[1])),
            rope_lengths=tuple(float(r) for r in ropes),
            rope_end_xy=tuple(ends),
            target_xy=(float(target[0]), float(target[1])),
            physics=physics_for_seed(seed),
        )
    raise RuntimeError(f"no valid scenario for seed {seed} with {n_agents} agents")


def _agent_directions(rng: np.random.Generator, n_agents: int) -> list[float]:
    """Directions from the box to each agent."""
    start = rng.uniform(-np.pi, np.pi)
    if n_agents == 2:
        return [start, start + rng.uniform(*TWO_AGENT_SEPARATION)]
    spread = 2 * np.pi / n_agents
    return [start + i * spread + rng.uniform(-0.2, 0.2) * spread for i in range(n_agents)]


def pullable(box: np.ndarray, target: np.ndarray, agents: list[AgentPlacement]) -> bool:
    """Whether pulls towards the agents can carry the box to the target (a cone test)."""
    d = np.asarray(target) - np.asarray(box)
    units = [np.array([a.x, a.y]) - box for a in agents]
    units = [u / np.linalg.norm(u) for u in units]
    for u in units:
        cos = d @ u / np.linalg.norm(d)
        if cos >= np.cos(SINGLE_AGENT_CONE):
            return True
    for i in range(len(units)):
        for j in range(i + 1, len(units)):
            M = np.column_stack([units[i], units[j]])
            if abs(np.linalg.det(M)) < 1e-6:
                continue
            a, b = np.linalg.solve(M, d)
            if a >= 0 and b >= 0:
                return True
    return False


# fixed-position (paper, V-C2): DeRi-Bot's dual-robot evaluation keeps both robots where they are and
# draws only the box's start and the target. Wang & Qureshi (2023) give no coordinates we could copy,
# so ours: two agents on a circle around the scene centre, 120 degrees apart (the middle of the
# goal-reaching task's 80-160 degree range, which keeps a wide cone of pullable directions), facing
# the centre from 2.8 m, so that a 2.5-4.0 m rope with goal-reaching's slack reaches each arm.
FIXED_AGENT_DISTANCE = 2.8
FIXED_SEPARATION = np.radians(120.0)
FIXED_BOX_DISC_RADIUS = 0.4
FIXED_ROPE_END_AHEAD = 0.45
# distant-acquisition (paper, V-D): one agent at the origin facing +x, the box 4.5 + 0.5 i m away in
# episode i, within 15 degrees of the agent's heading; the rope runs from it to the arm's reach with
# goal-reaching's slack, whatever length that takes; the target is 0.1 m ahead of the agent.
DISTANT_FIRST_M = 4.5
DISTANT_STEP_M = 0.5
DISTANT_BEARING = np.radians(15.0)
DISTANT_TARGET_AHEAD = 0.1


def fixed_agents() -> tuple[AgentPlacement, AgentPlacement]:
    agents = []
    for angle in (0.0, FIXED_SEPARATION):
        x, y = FIXED_AGENT_DISTANCE * np.cos(angle), FIXED_AGENT_DISTANCE * np.sin(angle)
        agents.append(AgentPlacement(float(x), float(y), float(np.arctan2(-y, -x))))
    return tuple(agents)


def _rope_end(rng: np.random.Generator, agent: AgentPlacement, ahead: float) -> tuple[float, float]:
    end = np.array([agent.x, agent.y]) + agent.T_world_base()[:2, :2] @ np.array([ahead, rng.uniform(-0.12, 0.12)])
    return float(end[0]), float(end[1])


def _box_size(rng: np.random.Generator) -> tuple[float, float, float]:
    return tuple(float(rng.uniform(*r)) for r in (BOX_DEPTH_RANGE, BOX_WIDTH_RANGE, BOX_HEIGHT_RANGE))


def draw_fixed_position_scenario(seed: int, max_tries: int = 10_000) -> Scenario:
    """The fixed-position task: agents always at fixed_agents(); box start, target, box size and rope
    lengths drawn per seed under goal-reaching's rules."""
    rng = np.random.default_rng(seed)
    agents = fixed_agents()
    for _ in range(max_tries):
        box = _uniform_disc(rng, FIXED_BOX_DISC_RADIUS)
        ends = [_rope_end(rng, a, FIXED_ROPE_END_AHEAD) for a in agents]
        ropes = [float(np.linalg.norm(np.array(e) - box) + rng.uniform(*ROPE_SLACK_RANGE)) for e in ends]
        if not all(ROPE_LENGTH_RANGE[0] <= r <= ROPE_LENGTH_RANGE[1] for r in ropes):
            continue
        target = box + _uniform_annulus(rng, *TARGET_DISTANCE_RANGE)
        if not pullable(box, target, list(agents)):
            continue
        if not all(in_view(a, box) and in_view(a, target) for a in agents):
            continue
        if any(np.hypot(target[0] - a.x, target[1] - a.y) < MIN_TARGET_AGENT_DISTANCE for a in agents):
            continue
        return Scenario(seed=seed, agents=agents, box_size=_box_size(rng), box_xy=(float(box[0]), float(box[1])),
                        rope_lengths=tuple(ropes), rope_end_xy=tuple(ends),
                        target_xy=(float(target[0]), float(target[1])), physics=physics_for_seed(seed))
    raise RuntimeError(f"no valid fixed-position scenario for seed {seed}")


def distant_box_distance(index: int) -> float:
    return DISTANT_FIRST_M + DISTANT_STEP_M * index


def draw_distant_scenario(seed: int, index: int) -> Scenario:
    """The distant-acquisition task's episode `index`: the box distant_box_distance(index) from the agent."""
    rng = np.random.default_rng(seed)
    agent = AgentPlacement(0.0, 0.0, 0.0)
    bearing = rng.uniform(-DISTANT_BEARING, DISTANT_BEARING)
    box = distant_box_distance(index) * np.array([np.cos(bearing), np.sin(bearing)])
    end = _rope_end(rng, agent, rng.uniform(*ROPE_END_AHEAD))
    rope = float(np.linalg.norm(np.array(end) - box) + rng.uniform(*ROPE_SLACK_RANGE))
    return Scenario(seed=seed, agents=(agent,), box_size=_box_size(rng), box_xy=(float(box[0]), float(box[1])),
                    rope_lengths=(rope,), rope_end_xy=(end,), target_xy=(DISTANT_TARGET_AHEAD, 0.0),
                    physics=physics_for_seed(seed))


def draw_task_scenario(task: str, seed: int, n_agents: int, index: int = 0) -> Scenario:
    """The scenario of one episode of a task (names as in app/evaluation/tasks.py)."""
    if task == "goal-reaching":
        return draw_scenario(seed, n_agents)
    if task == "fixed-position":
        return draw_fixed_position_scenario(seed)
    if task == "distant-acquisition":
        return draw_distant_scenario(seed, index)
    raise ValueError(f"no scenario for task {task!r}")


def _uniform_disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    return _uniform_annulus(rng, 0.0, radius)


def _uniform_annulus(rng: np.random.Generator, r_min: float, r_max: float) -> np.ndarray:
    r = np.sqrt(rng.uniform(r_min**2, r_max**2))
    a = rng.uniform(-np.pi, np.pi)
    return np.array([r * np.cos(a), r * np.sin(a)])
