"""One data-generation scene: a single agent, its rope and the box, drawn per seed, in the MuJoCo world.

The paper (Section III-G) generates its data with one robot and frequent resets, the box at random
distant positions and the environment randomised. Ours: the agent stands at the origin facing +x; the
box lies within 30 degrees of the camera's axis (inside its view, see sim_fakes/scenario.py), at
most 4 m away; box dimensions and rope length in the paper's ranges (Section V); the rope runs from
the box's rim to a free end inside the arm's reach; the look is randomised by sim_fakes/appearance.py.
How far the box lies comes two ways. In most scenes (SLACK_SCENES) the rope has the slack of the
goal-reaching task's start (0.15-1.0 m; sim_fakes/scenario.py uses 0.3-0.9 m), so the box sits about
a rope length away (2-4 m) and pulls soon move it. The rest place the box 1-4 m away whatever the
rope, so near boxes come with the metres of slack a long rope then has: what later steps of an
episode see, once pulls have brought the box in and left the rope in loops. (A first try with only
the second way left 47% of the pulls unable to move the box: a slack rope takes them up.)

Data generation is simulation by nature, so this module, like the --fake factory in app/rig/rig.py, is
one of the few places app/ reaches into sim_fakes/ (imported when a scene is built, not before).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from app.hardware.interfaces import Arm, Clock, Gripper, RGBDCamera
from app.hardware.motion_guard import MotionGuard
from app.perception.geometry import transform
from app.core.settings import Settings
from calibration.agent_calibration import AgentCalibration

BOX_DISTANCE_RANGE = (1.0, 4.0)  # from the agent's base (m)
SLACK_SCENES = 0.7  # fraction of the scenes drawn by their slack
SLACK_RANGE = (0.15, 1.0)  # rope length beyond the straight tie-to-end distance in those (m)
BOX_BEARING = np.radians(30.0)  # off the camera's axis; the view's half angle is about 43 degrees
ROPE_END_AHEAD = (0.35, 0.70)  # the rope's free end, ahead of the base (m) ...
ROPE_END_LATERAL = 0.30  # ... and to either side
ROPE_END_MAX_RADIUS = 0.75  # inside the reach (0.85 m less a margin)
MIN_SLACK = 0.15  # rope length beyond the straight box-to-end distance (m)

SECOND_AGENT_BEARING = (np.radians(100.0), np.radians(180.0))  # round from the first, seen from the box

SETTLE_CHUNK = 0.1  # s of physics between stillness checks
SETTLE_MIN, SETTLE_MAX = 0.2, 2.0  # s
STILL_SPEED = 0.02  # m/s or rad/s: every degree of freedom slower than this counts as at rest


def draw_datagen_scenario(seed: int, max_tries: int = 1000, second_rope_scenes: float = 0.0):
    """A single-agent scenario, with a second rope in `second_rope_scenes` of them; the same seed
    always gives the same scenario."""
    from sim_fakes.scenario import (
        BOX_DEPTH_RANGE, BOX_HEIGHT_RANGE, BOX_WIDTH_RANGE, ROPE_LENGTH_RANGE, AgentPlacement, Scenario,
    )
    from sim_fakes.physics import physics_for_seed

    rng = np.random.default_rng([seed, 0xDA7A])
    for _ in range(max_tries):
        rope = rng.uniform(*ROPE_LENGTH_RANGE)
        bearing = rng.uniform(-BOX_BEARING, BOX_BEARING)
        u = np.array([np.cos(bearing), np.sin(bearing)])
        end = np.array([rng.uniform(*ROPE_END_AHEAD), rng.uniform(-ROPE_END_LATERAL, ROPE_END_LATERAL)])
        if rng.random() < SLACK_SCENES:
            # The box's centre where its distance to the rope's end is the rope less the slack, plus
            # about the 7 cm from its rim (the tie) to its centre: on the ray along the bearing.
            reach = rope - rng.uniform(*SLACK_RANGE) + 0.07
            along = u @ end
            distance = along + np.sqrt(max(along**2 - end @ end + reach**2, 0.0))
        else:
            distance = rng.uniform(*BOX_DISTANCE_RANGE)
        box = distance * u
        # The tie sits on the box's rim, at least 0.05 m nearer the rope's end than the box's centre.
        if (not BOX_DISTANCE_RANGE[0] <= distance <= BOX_DISTANCE_RANGE[1] or np.linalg.norm(end) > ROPE_END_MAX_RADIUS
                or np.linalg.norm(box - end) > rope - MIN_SLACK + 0.05):
            continue
        size = tuple(float(rng.uniform(*r)) for r in (BOX_DEPTH_RANGE, BOX_WIDTH_RANGE, BOX_HEIGHT_RANGE))
        scenario = Scenario(seed=seed, agents=(AgentPlacement(0.0, 0.0, 0.0),), box_size=size,
                            box_xy=(float(box[0]), float(box[1])), rope_lengths=(float(rope),),
                            rope_end_xy=((float(end[0]), float(end[1])),),
                            target_xy=(float(box[0]), float(box[1])),  # unused: targets come in hindsight
                            physics=physics_for_seed(seed))
        # Its own stream, so that the one-rope scenes stay what they were whatever the fraction.
        second = np.random.default_rng([seed, 0x2A0E])
        return with_second_rope(scenario, second) if second.random() < second_rope_scenes else scenario
    raise RuntimeError(f"no data-generation scenario for seed {seed}")


def with_second_rope(scenario, rng: np.random.Generator):
    """`scenario` with another agent beyond the box, 100-180 degrees round from the first as seen from
    the box, its rope tied to the box and lying out towards it with goal-reaching's rope length and
    slack (sim_fakes/scenario.py)."""
    from sim_fakes.scenario import ROPE_END_AHEAD, ROPE_LENGTH_RANGE, ROPE_SLACK_RANGE, AgentPlacement

    box = np.array(scenario.box_xy)
    towards_first = np.arctan2(-box[1], -box[0])  # the first agent stands at the origin
    angle = towards_first + rng.choice([-1.0, 1.0]) * rng.uniform(*SECOND_AGENT_BEARING)
    u = np.array([np.cos(angle), np.sin(angle)])
    rope = rng.uniform(*ROPE_LENGTH_RANGE)
    end = box + u * (rope - rng.uniform(*ROPE_SLACK_RANGE))
    base = end + u * rng.uniform(*ROPE_END_AHEAD)
    agent = AgentPlacement(float(base[0]), float(base[1]), float(np.arctan2(-u[1], -u[0])))
    return replace(scenario, agents=scenario.agents + (agent,), rope_lengths=scenario.rope_lengths + (float(rope),),
                   rope_end_xy=scenario.rope_end_xy + ((float(end[0]), float(end[1])),))


@dataclass
class SimAgent:
    """The world of one scene and the agent acting in it, through the same interfaces as the lab's."""

    world: object  # sim_fakes.world.SimWorld
    arm: Arm
    gripper: Gripper
    camera: RGBDCamera
    clock: Clock
    calibration: AgentCalibration
    renderer: object  # mujoco.Renderer, closed with the scene

    def box_indicator_true(self) -> np.ndarray:
        """Where the position indicator really is (the top centre of the box), base frame."""
        world = self.world
        p = world.data.geom_xpos[world.model.geom("indicator").id]
        return transform(np.linalg.inv(world.T_world_base[0]), p[None])[0]

    def settle(self) -> float:
        """Step until everything is at rest (at least SETTLE_MIN, at most SETTLE_MAX s); the time taken.
        A fixed wait would mostly simulate a box that has already stopped."""
        world, t0 = self.world, self.world.time
        world.step(SETTLE_MIN)
        while world.time - t0 < SETTLE_MAX - 1e-9 and np.abs(world.data.qvel).max() > STILL_SPEED:
            world.step(SETTLE_CHUNK)
        return world.time - t0

    def close(self) -> None:
        self.renderer.close()


def build_scene(seed: int, settings: Settings, image_size: tuple[int, int], scenario=None,
                second_rope_scenes: float = 0.0) -> SimAgent:
    """The world of scene `seed` with its randomised look, at rest, the arm out of the camera's view;
    `scenario` replaces the scene's drawn one (benchmarks/second_rope.py varies it).

    Empty-handed arm moves take no simulated time (FakeArm's instant_free_moves): the arm is mocap
    and touches nothing, so only moves that hold the rope need physics.
    """
    import mujoco

    from sim_fakes.appearance import draw_appearance
    from sim_fakes.arm import FakeArm
    from sim_fakes.camera import FakeRGBDCamera
    from sim_fakes.clock import SimClock
    from sim_fakes.gripper import FakeGripper
    from sim_fakes.world import SimWorld, T_base_camera

    appearance = draw_appearance(seed)
    world = SimWorld(scenario or draw_datagen_scenario(seed, second_rope_scenes=second_rope_scenes),
                     appearance=appearance)
    width, height = image_size
    renderer = mujoco.Renderer(world.model, height, width)
    guard = MotionGuard.from_settings(settings)
    arm = FakeArm(world, 0, guard, settings.retreat_xyz, instant_free_moves=True)
    agent = SimAgent(world=world, arm=arm, gripper=FakeGripper(world, arm),
                     camera=FakeRGBDCamera(world, renderer, 0, seed=seed, appearance=appearance),
                     clock=SimClock(world), calibration=AgentCalibration(T_base_camera(), world.T_world_base[0]),
                     renderer=renderer)
    agent.settle()  # the freshly laid rope
    return agent
