"""Assemble a rig on a MuJoCo world: one world per episode with a camera per agent, and per agent
either the fake arm and gripper (--fake) or the real UR5e adapter and Robotiq client talking to a
controller (the loopback emulator) that the world follows (--robot ur5e --camera fake)."""

from __future__ import annotations

from dataclasses import replace
from typing import Callable

import mujoco
import numpy as np

from app.core.errors import UserError
from app.hardware.interfaces import Arm, Clock, Gripper
from app.hardware.motion_guard import MotionGuard
from app.rig.rig import Agent, AgentSpec, Rig, RigRequest, WorldTruth, motion_guard
from calibration.agent_calibration import AgentCalibration
from sim_fakes.appearance import PLAIN, Appearance
from sim_fakes.arm import FakeArm
from sim_fakes.camera import FakeRGBDCamera
from sim_fakes.clock import SimClock
from sim_fakes.gripper import FakeGripper
from sim_fakes.human import SimulatedHuman
from sim_fakes.held_rope import hold_rope_ends
from sim_fakes.scenario import draw_task_scenario
from sim_fakes.shifts import WorldSetup, apply as apply_shifts, believed_camera_pose
from sim_fakes.world import IMAGE_HEIGHT, IMAGE_WIDTH, SimWorld, T_base_camera


MONITOR_WIDTH, MONITOR_HEIGHT = 212, 120  # quarter-size views for watching the human: cheap to render
# Under software GL a frame's cost is mostly fixed, not per pixel: resolving the 4x multisampled
# offscreen buffer (sized for the full camera) and tessellating the ropes' 55 capsules at 28 x 16.
# Without multisampling and at 8 x 8 a monitor frame takes 17 instead of 65 ms (measured, Xeon 2.0 GHz),
# and 0.8% of its pixels differ by over 30 levels (edges). The turn-taking audit's verdicts over its
# 60 sessions are the same with either view (benchmarks/turn_taking.py; a few sessions take another course).
MONITOR_QUALITY = {"offsamples": 0, "numslices": 8, "numstacks": 8}

# (world, agent index, guard, the shifted setup) -> the agent's arm and gripper
ArmMaker = Callable[[SimWorld, int, MotionGuard, WorldSetup], tuple[Arm, Gripper]]


def monitor_renderer(model: mujoco.MjModel) -> mujoco.Renderer:
    """A renderer for the human-watch views. The quality settings are read when the GL context is
    made, so they are set only for that and restored: the perception cameras render as before."""
    quality = model.vis.quality
    saved = {name: getattr(quality, name) for name in MONITOR_QUALITY}
    try:
        for name, value in MONITOR_QUALITY.items():
            setattr(quality, name, value)
        return mujoco.Renderer(model, MONITOR_HEIGHT, MONITOR_WIDTH)
    finally:
        for name, value in saved.items():
            setattr(quality, name, value)


def build_fake_rig(request: RigRequest, seed: int, settings, appearance: Appearance = PLAIN) -> Rig:
    """`appearance`: how the world looks (sim_fakes.appearance.draw_appearance(seed) for a random look)."""
    def fake_arm(world: SimWorld, i: int, guard: MotionGuard, setup: WorldSetup) -> tuple[Arm, Gripper]:
        arm = FakeArm(world, i, guard, settings.retreat_xyz, pull_short_m=setup.pull_short_m)
        return arm, FakeGripper(world, arm, miss_rate=setup.grasp_miss_rate)

    return _build_rig(request, seed, settings, [None] * request.n_agents, fake_arm, SimClock, appearance)


def build_world_following_rig(request: RigRequest, seed: int, settings) -> Rig:
    """The UR5e adapter and the Robotiq client against the controllers at the agents' hosts; the world
    follows each arm (WorldFollower), its ropes decide the grasps (WorldGripper), its cameras look. With
    a human partner watched by camera, the simulated human acts in that world (in its time, which the
    clock's timeline maps to the rig's)."""
    from app.hardware.ur5e.arm import open_ur5e_agent, probe_controller
    from sim_fakes.world_follower import FollowingClock, WorldFollower, WorldGripper, WorldTimeline

    timeline = WorldTimeline()
    if any(name == "pull-short-mm" for name, _ in request.shift):
        # The shift is the arm's: it stops short and reports where. Here the arm is the controller the
        # real client drives, and the world only follows the TCP that controller reports.
        raise UserError("the pull-short-mm shift needs the fake arms (--fake): with --robot ur5e the arm is the "
                        "controller the UR5e client drives, and the world follows the pose it reports")
    for spec in request.agents:  # a wrong host is said before the world is built
        probe_controller(spec.host)

    def ur5e(world: SimWorld, i: int, guard: MotionGuard, setup: WorldSetup) -> tuple[Arm, Gripper]:
        arm, robotiq = open_ur5e_agent(request.agents[i].host, guard)
        try:
            follower = WorldFollower(world, i, timeline=timeline)
            arm.on_poll = follower
            follower(arm.tcp_pose(), arm.joint_positions())  # the world's arm starts where the real one is
            return arm, WorldGripper(robotiq, world, i, follower, miss_rate=setup.grasp_miss_rate)
        except BaseException:
            robotiq.disconnect()
            arm.close()
            raise

    return _build_rig(request, seed, settings, list(request.agents), ur5e,
                      lambda world: FollowingClock(world, timeline))


def _build_rig(request: RigRequest, seed: int, settings, specs: list[AgentSpec | None], make_arm: ArmMaker,
               make_clock: Callable[[SimWorld], Clock], appearance: Appearance = PLAIN) -> Rig:
    """specs: per agent its hardware description (name, limits), None for a fake agent. The request's
    reality-gap shift (sim_fakes/shifts.py) changes the scenario's physics and the look before the
    world is built, the calibration each agent is given, and the arms' pulls and grasps."""
    n_agents = len(specs)
    with_human = request.human in ("sim", "camera", "camera+keys")  # the simulated human, where cameras watch
    scenario = draw_task_scenario(request.task, seed, n_agents, request.episode_index)
    setup = apply_shifts(WorldSetup(scenario.physics, appearance), request.shift)
    scenario, appearance = replace(scenario, physics=setup.physics), setup.appearance
    world = SimWorld(scenario, with_human=with_human, appearance=appearance)
    miscalibration = np.random.default_rng([seed, 0xCA1B])  # its own stream: nothing else draws from it
    renderer = mujoco.Renderer(world.model, IMAGE_HEIGHT, IMAGE_WIDTH)
    renderers = [renderer]
    agents: list[Agent] = []
    try:
        for i, spec in enumerate(specs):
            arm, gripper = make_arm(world, i, motion_guard(settings, spec), setup)
            agents.append(
                Agent(
                    name=spec.name if spec is not None else f"agent{i}",
                    arm=arm,
                    gripper=gripper,
                    camera=FakeRGBDCamera(world, renderer, i, seed=seed * 1000 + i, appearance=appearance),
                    calibration=AgentCalibration(believed_camera_pose(T_base_camera(), setup, miscalibration),
                                                 world.T_world_base[i]),
                    rope_length_m=scenario.rope_lengths[i],
                )
            )
        monitors, human = [], None
        if with_human:
            small = monitor_renderer(world.model)
            renderers.append(small)
            monitors = [FakeRGBDCamera(world, small, i, seed=seed * 1000 + 100 + i, depth=False, appearance=appearance)
                        for i in range(n_agents)]
            human = SimulatedHuman(world, request.human_behaviour, seed, np.array(world.scenario.target_xy))
    except BaseException:  # arms that did connect are stopped and released again
        Rig(agents, SimClock(world), np.zeros(2), on_close=[r.close for r in renderers]).close(quiet=True)
        raise
    # Let the freshly laid ropes settle before the first look.
    world.step(1.0)
    if request.rope_attached:  # DeRi-Bot's setup: every gripper holds its rope's end from the start
        hold_rope_ends(world, agents, settings)
    truth = WorldTruth(box_position=world.box_position, rope_points=world.rope_points, human=human)
    return Rig(
        agents=agents,
        clock=make_clock(world),
        target_world=np.array(world.scenario.target_xy),
        truth=truth,
        on_close=[r.close for r in renderers],
        monitors=monitors,
        confirm=request.confirm,
    )
