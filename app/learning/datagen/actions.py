"""The random IGP actions that data generation executes, and why they are drawn the way they are.

Labels come in hindsight (Section III-G): an instance's target is wherever the box went. GPN then
learns which grasps produce which outcomes and PPN the pull that produced an outcome, so the actions
must (a) often move the box, in many directions and by many distances, or the nets mostly learn
"nothing happens"; and (b) still cover the whole workspace, because at run time DPN scores pull
points sampled all over it (N(eta, 0.5 m^2)) and must know which of them do nothing.

- Grasp: a cell of the reach map r (rope the arm can grasp, as perceived), uniformly; the point is
  where that cell's rope pixel nearest its centre meets the floor (maps.map_pixel_to_ground, the
  conversion the learned policy uses at run time), at the rope's grasp height. Whether it holds is
  the world's call.
- Pull point: anywhere the tool can go tool-down (the workspace, less the policies' reach margin),
  at a height of 3-30 cm, on a straight line from the grasp that passes clear of the base. With
  probability TENSION_FRACTION it must also move the grasp at least MIN_AWAY_M further from the box
  (ropes only pull: that is what takes up slack and moves the box; the distance beyond the slack sets
  how far); the rest are unconstrained, pulls towards the box included, which leave it where it is.
  The odd point the UR5e has no tool-down joint solution for is refused by the arm, like on the rig,
  and that instance is dropped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.perception import maps as mp
from app.core.settings import Settings
from calibration.agent_calibration import AgentCalibration

TENSION_FRACTION = 0.8
MIN_AWAY_M = 0.10
PULL_HEIGHT_RANGE = (0.03, 0.30)  # TCP height of the pull point (m); higher lifts more rope off the floor
MAX_TRIES = 200


@dataclass(frozen=True)
class SampledAction:
    grasp_pixel: np.ndarray  # (row, col) in the w x w maps
    grasp_base: np.ndarray  # (3,)
    pull_base: np.ndarray  # (3,)


def sample_grasp(rng: np.random.Generator, reach_map: np.ndarray, labels_full: np.ndarray, frame_intrinsics,
                 calibration: AgentCalibration, settings: Settings, size: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(grasp pixel, grasp point) on the reachable rope, or None when the arm reaches none of it."""
    cells = np.argwhere(reach_map == 1)
    for k in rng.permutation(len(cells))[:MAX_TRIES]:
        rc = cells[k]
        ground = mp.map_pixel_to_ground(rc[None], frame_intrinsics, calibration, size, labels_full=labels_full)[0]
        if not np.all(np.isfinite(ground)):
            continue
        if settings.grasp_admitted(ground):
            return rc.astype(np.int16), np.array([ground[0], ground[1], settings.grasp_height])
    return None


def sample_pull(rng: np.random.Generator, grasp: np.ndarray, box_xy: np.ndarray,
                settings: Settings, held: bool = False) -> np.ndarray | None:
    """A pull point for the grasp (see the module's note), or None when none is found. `held`: the
    pull starts from a rope end already in the gripper (DeRi-Bot), which may lie outside the margin;
    its line is then checked against the full workspace, as the policy cuts such a pull."""
    workspace = settings.workspace.shrunk(settings.reach_margin)
    line_check = settings.workspace if held and not workspace.contains(grasp) else workspace
    away = grasp[:2] - np.asarray(box_xy)[:2]
    away /= max(np.linalg.norm(away), 1e-9)
    tension = rng.random() < TENSION_FRACTION
    for _ in range(MAX_TRIES):
        z = rng.uniform(*PULL_HEIGHT_RANGE)
        outer = workspace.horizontal_reach(z)
        radius = np.sqrt(rng.uniform(workspace.min_radius**2, outer**2))  # uniform over the disc's area
        angle = rng.uniform(-np.pi, np.pi)
        pull = np.array([radius * np.cos(angle), radius * np.sin(angle), z])
        if tension and (pull[:2] - grasp[:2]) @ away < MIN_AWAY_M:
            continue
        if line_check.segment_violation(grasp, pull) is not None:
            continue
        return pull
    return None


def sample_action(rng: np.random.Generator, reach_map: np.ndarray, labels_full: np.ndarray, frame_intrinsics,
                  calibration: AgentCalibration, box_xy: np.ndarray, settings: Settings,
                  size: int) -> SampledAction | None:
    grasp = sample_grasp(rng, reach_map, labels_full, frame_intrinsics, calibration, settings, size)
    if grasp is None:
        return None
    pixel, point = grasp
    pull = sample_pull(rng, point, box_xy, settings)
    if pull is None:
        return None
    return SampledAction(pixel, point, pull)
