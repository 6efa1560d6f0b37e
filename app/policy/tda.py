"""The paper's model-based baselines (Section V-A), computed from the perceived state.

TDA, tension-driven: grab the rope, lift it to the height of the robot's base (here the shoulder,
where a floor-mounted UR5e reaches furthest), then pull along a path parallel to, and as long as,
the object-to-target vector.
G-TDA, goal-directed: after lifting, first move the rope to the nearest point on the line through
the object along the object-to-target vector, then pull along that direction.

Choices the paper leaves open, ours: the acting agent is the one the box would move most directly
towards the target by being pulled towards it (ropes only pull); the grasp is the reachable rope
point furthest from the base, which takes up the most slack and so puts the rope under tension.
"""

from __future__ import annotations

import numpy as np

from app.policy.types import AgentObservation, IGPAction, Observation, Policy


class TensionDriven(Policy):
    name = "tda"
    goal_directed = False

    def __init__(self, grasp_height: float, pull_height: float, reach_margin: float):
        self.grasp_height = grasp_height
        self.pull_height = pull_height
        self.reach_margin = reach_margin

    def decide(self, obs: Observation) -> IGPAction | None:
        if obs.box_world is None:
            return None
        to_target = obs.target_world - obs.box_world
        distance = float(np.linalg.norm(to_target))
        if distance < 1e-6:
            return None
        direction = to_target / distance
        candidates = []
        for i, agent in enumerate(obs.agents):
            grasp = self._grasp_point(agent)
            if grasp is None:
                continue
            towards_agent = agent.base_xy_world - obs.box_world
            alignment = float(direction @ towards_agent / np.linalg.norm(towards_agent))
            candidates.append((alignment, i, grasp))
        if not candidates:
            return None
        _, i, grasp = max(candidates, key=lambda c: c[0])
        agent = obs.agents[i]
        return IGPAction(i, grasp, self._pull_path(agent, grasp, obs.box_world, direction, distance))

    def _grasp_point(self, agent: AgentObservation) -> np.ndarray | None:
        rope = agent.view.rope_points_base
        if len(rope) == 0:
            return None
        radius = np.linalg.norm(rope[:, :2], axis=1)
        limit = agent.workspace.horizontal_reach(self.grasp_height) - self.reach_margin
        reachable = rope[(radius <= limit) & (radius >= agent.workspace.min_radius)]
        reachable = reachable[[agent.workspace.contains([*p[:2], self.grasp_height]) for p in reachable]]
        if len(reachable) == 0:
            return None
        far = reachable[np.argmax(np.linalg.norm(reachable[:, :2], axis=1))]
        return np.array([far[0], far[1], self.grasp_height])

    def _pull_path(self, agent: AgentObservation, grasp: np.ndarray, box_world: np.ndarray,
                   direction_world: np.ndarray, distance: float) -> tuple[np.ndarray, ...]:
        R = agent.T_world_base[:2, :2].T
        direction = np.append(R @ direction_world, 0.0)  # object-to-target, in the base frame
        workspace = agent.workspace.shrunk(self.reach_margin)
        lifted = workspace.project(np.array([grasp[0], grasp[1], self.pull_height]))
        path = [lifted]
        if self.goal_directed:
            box = agent.to_base(box_world, self.pull_height)
            on_line = box + direction * float((lifted - box) @ direction)
            path.append(workspace.clip_segment(lifted, workspace.project(on_line)))
        path.append(workspace.clip_segment(path[-1], workspace.project(path[-1] + direction * distance)))
        return tuple(path)


class GoalDirectedTensionDriven(TensionDriven):
    name = "g-tda"
    goal_directed = True


POLICIES = {cls.name: cls for cls in (TensionDriven, GoalDirectedTensionDriven)}
