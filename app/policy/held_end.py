"""Where DeRi-Bot's held rope end goes in s: the pixel PPN and DPN see as the grasp (label 4).

DeRi-Bot (Wang & Qureshi 2023) starts with the rope's end in the gripper, so there is no grasp to
choose: the held end is where every pull starts. The policy at decision time and the held-primitive
data generation draw it the same way, so the nets learn from the input they are given.
"""

from __future__ import annotations

import numpy as np

from app.perception.maps import cell_ground_points, ground_to_map_pixel
from app.perception.segmentation import ROPE
from calibration.agent_calibration import AgentCalibration


def held_end_pixel(tcp_base: np.ndarray, intrinsics, calibration: AgentCalibration, labels: np.ndarray,
                   size: int) -> np.ndarray | None:
    """The ground cell under the tool if the camera sees it, else the rope cell of `labels` (the w x w
    s) nearest to it on the ground (the end is out of view, the rope runs on from there); None when
    there is no rope in s either."""
    tcp = np.asarray(tcp_base, dtype=float)
    on_ground = np.array([[tcp[0], tcp[1], 0.0]])
    rc = ground_to_map_pixel(on_ground, intrinsics, calibration, size)[0]
    if rc[0] >= 0:
        return rc
    rope = np.argwhere(labels == ROPE)
    if len(rope) == 0:
        return None
    ground = cell_ground_points(intrinsics, calibration, size)[rope[:, 0], rope[:, 1]]
    return rope[np.nanargmin(np.linalg.norm(ground[:, :2] - tcp[:2], axis=1))]
