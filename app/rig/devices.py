"""The composition root: the one place that decides whether a run gets fake or real devices.

Real devices (UR5e arms with Robotiq grippers, D455 cameras) are built here. The simulated ones
live in sim_fakes/, which registers its builders with `register` when it is imported; this module
imports it only when a user asked for the fake world (--fake), the simulated camera (--camera fake,
a MuJoCo world following arms driven through ur-rtde) or another simulated service. Nothing else in
app/ imports sim_fakes, except the simulated-data generator (an import contract checks it).
"""

from __future__ import annotations

import importlib
from dataclasses import fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from app.core.errors import InvalidValue, UserError, one_line
from app.core.workspace import Workspace
from app.rig.rig import Agent, AgentSpec, Rig, RigRequest, WallClock, motion_guard, run_all, watches_cameras

REPLAY_WAIT_MS = 5000  # one pipeline wait of a replayed recording (see _open_hardware_rig)
SIMULATION_MODULE = "sim_fakes.registration"

# Simulated services by name: "rig.fake", "rig.world-following", "controller-emulator",
# "perception-scene", "calibration-devices". Filled by sim_fakes on import.
_SIMULATED: dict[str, Callable] = {}


def register(name: str, builder: Callable) -> None:
    """Called by sim_fakes for each simulated service it offers."""
    _SIMULATED[name] = builder


def simulated(name: str) -> Callable:
    """The simulated service `name`, loading sim_fakes the first time one is asked for."""
    if name not in _SIMULATED:
        importlib.import_module(SIMULATION_MODULE)
    try:
        return _SIMULATED[name]
    except KeyError:
        raise LookupError(f"sim_fakes registers no simulated service {name!r}") from None


def open_episode(request: RigRequest, settings, seed: int) -> Rig:
    """A rig ready for one episode: a freshly drawn fake world, the UR5e arms driving a fresh MuJoCo
    world that the simulated cameras render, or the lab's arms and cameras."""
    if request.fake:
        return simulated("rig.fake")(request, seed, settings)
    if request.camera == "fake":
        return simulated("rig.world-following")(request, seed, settings)
    return _open_hardware_rig(request, settings, seed)


def _open_hardware_rig(request: RigRequest, settings, seed: int) -> Rig:
    """UR5e arms with their Robotiq grippers, and a D455 (or its recording) per agent, each with the
    calibration file `deri calibrate` wrote for it. Cameras open first: a missing camera is found
    before any control script runs on an arm. A human partner watched by camera is looked for through
    every agent's camera, with the glove colour its calibration file holds."""
    from app.hardware.d455.camera import D455Camera, D455Settings
    from app.hardware.ur5e.arm import open_ur5e_agent
    from calibration.files import load_calibration

    clock = WallClock()
    opened: list[Callable[[], None]] = []
    agents = []
    try:
        cameras, calibrations, specs, watch_colours = [], [], [], []
        for spec in request.agents:  # app.rig.config.hardware_request saw to target and calibration files
            calibration, extras = load_calibration(spec.calibration)
            if watches_cameras(request.human):
                watch_colours.append(_glove_colours(spec, extras, request.human))
            spec = _calibrated(spec, extras)
            # A replay hands out every recorded frame in order, one per read: at the episode's pace,
            # so each look sees the next frame, however long the arms took in between. It keeps no
            # frame rate, so its waits are long: on a loaded machine the file's first frames took over
            # the live camera's 3 x 1 s, and the replay was given up as ended.
            camera_settings = D455Settings(real_time=False, wait_timeout_ms=REPLAY_WAIT_MS) if spec.replay \
                else D455Settings()
            camera = D455Camera(spec.camera_serial, camera_settings, replay=spec.replay,
                                record=_episode_recording(spec.record, seed), clock=clock)
            opened.append(camera.close)
            cameras.append(camera)
            calibrations.append(calibration)
            specs.append(spec)
        for spec, camera, calibration in zip(specs, cameras, calibrations):
            arm, gripper = open_ur5e_agent(spec.host, motion_guard(settings, spec))
            opened.extend([arm.close, gripper.disconnect])
            agents.append(Agent(spec.name, arm, gripper, camera, calibration, spec.rope_length_m))
    except BaseException:
        run_all(list(reversed(opened)), reraise=False)
        raise
    return Rig(agents=agents, clock=clock, target_world=np.array(request.target_xy, dtype=float),
               confirm=request.confirm, monitor_thresholds=watch_colours)


def _glove_colours(spec: AgentSpec, extras: dict, human: str):
    """The colours an agent's camera sees the partner by: its calibrated scene colours and glove."""
    if extras["glove"] is None:
        raise UserError(f"--human {human}: {spec.calibration} (agent {spec.name}) has no glove colour; put the "
                        "participant's glove in view and run `deri calibrate --steps glove`")
    return replace(extras["colour_thresholds"], hand=extras["glove"])


def _episode_recording(path: str | None, seed: int) -> str | None:
    """FILE.db3 -> FILE-seed0007.db3: every episode opens its camera anew, and must not overwrite
    the recording of the one before."""
    if path is None:
        return None
    p = Path(path)
    return str(p.with_name(f"{p.stem}-seed{seed:04d}{p.suffix}"))


def _calibrated(spec: AgentSpec, extras: dict) -> AgentSpec:
    """The agent as its calibration file completes it: the camera the calibration was made with, and
    the workspace its reach step measured, tightened by what the rig config asks for."""
    serial = extras["camera_serial"]
    if spec.camera_serial is not None and serial is not None and spec.camera_serial != serial:
        raise UserError(f"agent {spec.name}: camera {spec.camera_serial} is asked for, but {spec.calibration} was "
                        f"made with camera {serial}; calibrate this camera or name {serial}")
    return replace(spec, camera_serial=spec.camera_serial or serial,
                   workspace=calibrated_workspace(extras["workspace"], spec))


def calibrated_workspace(calibrated: Workspace, spec: AgentSpec) -> Workspace:
    """The workspace an agent's guard keeps on a calibrated rig: the calibrated one, with each field the
    rig config asks for ([settings.workspace], then [agents.limits.workspace]) in place of its own. The
    config may only tighten it: a field that reaches outside the calibrated workspace (a larger box or
    reach, a smaller minimum radius) is one line naming the config's key, the value and the calibrated
    bound; fields it does not ask for stay the calibration's."""
    if spec.workspace is None:
        return calibrated
    # An AgentSpec made in code, not from a config file, asks for every field of its workspace.
    where = dict(spec.workspace_keys) or {f.name: f"agent {spec.name}'s workspace.{f.name}" for f in fields(Workspace)}
    try:
        merged = replace(calibrated, **{field: getattr(spec.workspace, field) for field in where})
    except InvalidValue as exc:
        raise UserError(one_line(f"{where.get(exc.key, spec.calibration)}: with the rest of the calibrated workspace "
                                 f"of {spec.calibration}: {exc.why}")) from None
    widened = merged.widening(calibrated)
    if widened is not None:
        field, why = widened
        raise UserError(one_line(f"{where.get(field, field)}: {why}, the calibrated {field} of {spec.calibration} "
                                 f"(agent {spec.name}): the rig config may only tighten the calibrated workspace, "
                                 "never widen it"))
    return merged
