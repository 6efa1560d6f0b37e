"""A simulated human partner: a gloved hand that comes down from above, grasps a rope, pulls it and
goes back up, at random moments, while the robots work. It runs inside the physics loop, so it acts
during robot waits and robot motions alike, and the robots only learn of it through their cameras.

Behaviours: `cooperative` pulls the rope that moves the box towards the target, with noise, every
10 s on average; `erratic` grasps any rope and pulls any way, every 5 s on average; `idle` never acts.
`touching` intervals (hand below TOUCH_HEIGHT or holding a rope) are the truth tests compare with;
`in_view` intervals (some point of the glove or forearm inside some agent camera's field of view) are
when a camera could first have seen the partner, a stricter truth for how soon a motion stops.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim_fakes.camera import camera_intrinsics
from sim_fakes.world import HUMAN_PARK_HEIGHT, ROPE_LINK_LENGTH, SimWorld, T_base_camera

BEHAVIOURS = ("cooperative", "idle", "erratic")
MEAN_GAP_S = {"cooperative": 10.0, "erratic": 5.0}  # a cooperative partner acts about once per robot turn
FREE_SPEED = 0.8  # m/s, the hand in the air
REACH_SPEED = 0.6  # m/s, coming down to the rope and going back up
PULL_SPEED = 0.2  # m/s
GRASP_HEIGHT = 0.012
LIFT_HEIGHT = 0.15
TOUCH_HEIGHT = 0.3  # below this the hand is in the scene: the truth of "the human is acting"
HOLD_TIME = 0.3  # s to close or open the hand
ARM_POINTS = np.array([0.0, 0.15, 0.3, 0.45, 0.6])  # heights above the hand: the glove and its forearm


@dataclass
class _Leg:
    goal: np.ndarray
    speed: float
    then: str | None = None  # "grasp", "release" or None on arrival


@dataclass
class SimulatedHuman:
    world: SimWorld
    behaviour: str
    seed: int
    target_xy: np.ndarray
    touching: list[list[float]] = field(default_factory=list)  # [start, end] of each action, sim time
    in_view: list[list[float]] = field(default_factory=list)  # [start, end] in some camera's view, sim time
    actions: int = 0

    def __post_init__(self):
        if self.behaviour not in BEHAVIOURS:
            raise ValueError(f"unknown human behaviour {self.behaviour!r}; choose from {', '.join(BEHAVIOURS)}")
        self.rng = np.random.default_rng(self.seed)
        self.hand = self.world.model.body("human_hand").id
        box = self.world.box_position()[:2]
        angle = self.rng.uniform(-np.pi, np.pi)
        self.park = np.array([box[0] + 2.0 * np.cos(angle), box[1] + 2.0 * np.sin(angle), HUMAN_PARK_HEIGHT])
        self.position = self.park.copy()
        self.legs: list[_Leg] = []
        self.pause_until = 0.0
        self.held: int | None = None
        self.next_action = self._gap(self.world.time)
        self._views = [np.linalg.inv(T_world_base @ T_base_camera()) for T_world_base in self.world.T_world_base]
        self._K = camera_intrinsics()
        self._set_hand()
        self.world.actors.append(self.update)

    def _gap(self, now: float) -> float:
        if self.behaviour == "idle":
            return np.inf
        return now + 2.0 + self.rng.exponential(MEAN_GAP_S[self.behaviour])

    def is_touching(self) -> bool:
        return self.held is not None or self.position[2] < TOUCH_HEIGHT

    def update(self, t: float) -> None:
        """One physics step of the human."""
        was_touching = self.is_touching()
        if not self.legs and t >= self.next_action:
            self.legs = self._plan()
        if self.legs and t >= self.pause_until:
            self._advance(t)
        now_touching = self.is_touching()
        if now_touching and not was_touching:
            self.touching.append([t, np.inf])
        elif was_touching and not now_touching:
            self.touching[-1][1] = t
        seen, was_seen = self.in_a_view(), bool(self.in_view) and self.in_view[-1][1] == np.inf
        if seen and not was_seen:
            self.in_view.append([t, np.inf])
        elif was_seen and not seen:
            self.in_view[-1][1] = t

    def in_a_view(self) -> bool:
        """Some point of the glove or forearm projects into some agent camera's image."""
        if not self.legs:
            return False  # parked: above and away from every view
        points = np.column_stack([np.tile(self.position[:2], (len(ARM_POINTS), 1)), self.position[2] + ARM_POINTS,
                                  np.ones(len(ARM_POINTS))])
        K = self._K
        for T_cam_world in self._views:
            p = T_cam_world[:3] @ points.T
            ahead = p[2] > 0.05
            u = K.fx * p[0, ahead] / p[2, ahead] + K.cx
            v = K.fy * p[1, ahead] / p[2, ahead] + K.cy
            if np.any((u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)):
                return True
        return False

    def _advance(self, t: float) -> None:
        leg = self.legs[0]
        dt = self.world.model.opt.timestep
        delta = leg.goal - self.position
        dist = float(np.linalg.norm(delta))
        step = leg.speed * dt
        if dist > step:
            self.position = self.position + delta * (step / dist)
        else:
            self.position = leg.goal.copy()
            self.legs.pop(0)
            if leg.then == "grasp":
                self._grasp()
                self.pause_until = t + HOLD_TIME
            elif leg.then == "release":
                if self.held is not None:
                    self.world.untie(self.held)
                    self.held = None
                self.pause_until = t + HOLD_TIME
            if not self.legs:
                self.actions += 1
                self.next_action = self._gap(t)
        self._set_hand()

    def _set_hand(self) -> None:
        T = np.eye(4)
        T[:3, 3] = self.position
        self.world.set_mocap("human_hand", T)

    def _grasp(self) -> None:
        dist, rope, link, along = self.world.nearest_rope_link(self.position)
        if dist < 0.03:
            self.held = self.world.tie(f"human_{rope}_{link}", "human_hand", rope, link, along)

    def _plan(self) -> list[_Leg]:
        box = self.world.box_position()[:2]
        n_ropes = len(self.world.rope_links)
        if self.behaviour == "cooperative":
            to_target = self.target_xy - box
            direction = to_target / max(np.linalg.norm(to_target), 1e-9)
            # The rope towards which the box should go; pull its part near the box along the goal.
            towards = [np.array([a.x, a.y]) - box for a in self.world.scenario.agents]
            rope = int(np.argmax([d @ direction / np.linalg.norm(d) for d in towards]))
            distance = self.rng.uniform(0.5, 0.9)
            length = min(float(np.linalg.norm(to_target)), self.rng.uniform(0.25, 0.5))
            direction = direction + self.rng.normal(0.0, 0.15, 2)
        else:
            rope = int(self.rng.integers(n_ropes))
            distance = self.rng.uniform(0.3, 1.5)
            angle = self.rng.uniform(-np.pi, np.pi)
            direction = np.array([np.cos(angle), np.sin(angle)])
            length = self.rng.uniform(0.1, 0.6)
        direction = direction / np.linalg.norm(direction)
        links = self.world.rope_links[rope]
        link = min(int(distance / ROPE_LINK_LENGTH), len(links) - 1)
        grasp = self.world.data.xpos[links[link]].copy()
        pull = np.array([*(grasp[:2] + direction * length), LIFT_HEIGHT])
        high = lambda p: np.array([p[0], p[1], HUMAN_PARK_HEIGHT])  # noqa: E731
        return [
            _Leg(high(grasp), FREE_SPEED),
            _Leg(np.array([grasp[0], grasp[1], GRASP_HEIGHT]), REACH_SPEED, then="grasp"),
            _Leg(np.array([grasp[0], grasp[1], LIFT_HEIGHT]), PULL_SPEED),
            _Leg(pull, PULL_SPEED, then="release"),
            _Leg(high(pull), REACH_SPEED),
            _Leg(self.park.copy(), FREE_SPEED),
        ]
