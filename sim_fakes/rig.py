"""Assemble a fake rig: one MuJoCo world per episode with an arm, gripper and camera per agent."""

from __future__ import annotations

import mujoco
import numpy as np

from app.hardware.motion_guard import MotionGuard
from app.rig import Agent, Rig, RigRequest, WorldTruth
from calibration.agent_calibration import AgentCalibration
from sim_fakes.arm import FakeArm
from sim_fakes.camera import FakeRGBDCamera
from sim_fakes.clock import SimClock
from sim_fakes.gripper import FakeGripper
from sim_fakes.human import SimulatedHuman
from sim_fakes.scenario import draw_scenario
from sim_fakes.world import IMAGE_HEIGHT, IMAGE_WIDTH, SimWorld, T_base_camera


MONITOR_WIDTH, MONITOR_HEIGHT = 212, 120  # quarter-size views for watching the human: cheap to render


def build_fake_rig(request: RigRequest, seed: int, settings) -> Rig:
    n_agents = request.n_agents
    with_human = request.human == "sim"
    world = SimWorld(draw_scenario(seed, n_agents), with_human=with_human)
    renderer = mujoco.Renderer(world.model, IMAGE_HEIGHT, IMAGE_WIDTH)
    renderers = [renderer]
    guard = MotionGuard(settings.workspace, settings.max_speed, settings.max_acceleration)
    agents = []
    for i in range(n_agents):
        arm = FakeArm(world, i, guard, settings.retreat_xyz)
        agents.append(
            Agent(
                name=f"agent{i}",
                arm=arm,
                gripper=FakeGripper(world, arm),
                camera=FakeRGBDCamera(world, renderer, i, seed=seed * 1000 + i),
                calibration=AgentCalibration(T_base_camera(), world.T_world_base[i]),
            )
        )
    monitors, human = [], None
    if with_human:
        small = mujoco.Renderer(world.model, MONITOR_HEIGHT, MONITOR_WIDTH)
        renderers.append(small)
        monitors = [FakeRGBDCamera(world, small, i, seed=seed * 1000 + 100 + i, depth=False) for i in range(n_agents)]
        human = SimulatedHuman(world, request.human_behaviour, seed, np.array(world.scenario.target_xy))
    # Let the freshly laid ropes settle before the first look.
    world.step(1.0)
    truth = WorldTruth(box_position=world.box_position, rope_points=world.rope_points, human=human)
    return Rig(
        agents=agents,
        clock=SimClock(world),
        target_world=np.array(world.scenario.target_xy),
        truth=truth,
        on_close=[r.close for r in renderers],
        monitors=monitors,
    )
