"""What the fake world offers the application, registered with its composition root (app.rig.devices).

Importing this module is how the application loads the simulation: only when a user asks for it.
"""

from __future__ import annotations

from app.rig.devices import register


def _controller_emulator(host: str, robotiq: bool = False, q0=None):
    from sim_fakes.ur_controller import START_Q, URControllerEmulator

    return URControllerEmulator(host, robotiq=robotiq, q0=START_Q if q0 is None else q0)


def _perception_scene(seed: int, settings):
    from sim_fakes.ground_truth import random_scene

    return random_scene(seed, settings)


def _calibration_devices(n_agents: int, seed: int, settings, say):
    from sim_fakes.calibration_scene import open_calibration_devices

    return open_calibration_devices(n_agents, seed, settings, say)


def _fake_rig(request, seed: int, settings):
    from sim_fakes.rig import build_fake_rig

    return build_fake_rig(request, seed, settings)


def _world_following_rig(request, seed: int, settings):
    from sim_fakes.rig import build_world_following_rig

    return build_world_following_rig(request, seed, settings)


def _reality_gap_shifts():
    """The shifts' definitions, their parser and the sweep's standard set (sim_fakes/shifts.py)."""
    import sim_fakes.shifts

    return sim_fakes.shifts


def _calibration_values() -> dict:
    """The simulator's calibration, the same for every agent and episode: each camera's pose on its
    arm's base and its intrinsics (the bases' places are drawn per episode from its seed)."""
    from dataclasses import asdict

    from sim_fakes.camera import camera_intrinsics
    from sim_fakes.world import T_base_camera

    intrinsics = {key: value if isinstance(value, int) else float(value)
                  for key, value in asdict(camera_intrinsics()).items()}
    return {"T_base_cam": T_base_camera().tolist(), "intrinsics": intrinsics,
            "ground_plane": [0.0, 0.0, 1.0, 0.0]}


register("rig.fake", _fake_rig)
register("rig.world-following", _world_following_rig)
register("controller-emulator", _controller_emulator)
register("perception-scene", _perception_scene)
register("calibration-devices", _calibration_devices)
register("calibration-values", _calibration_values)
register("reality-gap-shifts", _reality_gap_shifts)
