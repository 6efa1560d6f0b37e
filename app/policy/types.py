"""What a policy sees and what it decides: plain data, no hardware."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.perception.state import AgentView
from app.workspace import Workspace


@dataclass(frozen=True)
class AgentObservation:
    view: AgentView
    T_world_base: np.ndarray
    workspace: Workspace

    @property
    def base_xy_world(self) -> np.ndarray:
        return self.T_world_base[:2, 3]

    def to_base(self, p_world_xy: np.ndarray, z: float = 0.0) -> np.ndarray:
        p = np.array([p_world_xy[0], p_world_xy[1], z, 1.0])
        return (np.linalg.inv(self.T_world_base) @ p)[:3]

    def to_world(self, p_base: np.ndarray) -> np.ndarray:
        return (self.T_world_base @ np.append(p_base, 1.0))[:3]


@dataclass(frozen=True)
class Observation:
    agents: list[AgentObservation]
    box_world: np.ndarray | None  # (x, y) fused over the agents that see it
    target_world: np.ndarray  # (x, y)


@dataclass(frozen=True)
class IGPAction:
    """Grasp the rope at `grasp` and move through `pull_path`, all in the agent's base frame.
    grasp None: DeRi-Bot's pull-only primitive, the rope end already held moves through `pull_path`."""

    agent: int
    grasp: np.ndarray | None  # (x, y, z)
    pull_path: tuple[np.ndarray, ...]  # waypoints after the grasp; the last is the pull point


class Policy:
    name = "policy"

    def begin_episode(self, truth) -> None:
        """Called before an episode's first decision with the simulator's WorldTruth (None on hardware):
        only the oracle baselines read it."""

    def decide(self, obs: Observation) -> IGPAction | None:
        """The next IGP action, or None when no agent can act."""
        raise NotImplementedError
