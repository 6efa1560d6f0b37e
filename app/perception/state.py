"""From one agent's RGB-D frame to what the policies use: the box position and the visible rope."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.hardware.interfaces import Frame
from app.perception import geometry
from app.perception.segmentation import INDICATOR, OBJECT, ROPE, ColourThresholds, segment
from calibration.agent_calibration import AgentCalibration

MIN_ROPE_PIXELS = 30  # fewer than this and the rope counts as out of view
MIN_BOX_PIXELS = 6
ROPE_STRIDE = 2  # every second rope pixel in each direction is plenty for the rope's shape


@dataclass(frozen=True)
class AgentView:
    """One agent's perceived state, in its base frame."""

    box_base: np.ndarray | None  # (x, y, z) of the box's top centre, None when not seen
    box_pixels: int
    rope_points_base: np.ndarray  # N x 3 points on the ground where rope is seen
    rope_visible: bool


def perceive(frame: Frame, calibration: AgentCalibration, thresholds: ColourThresholds) -> AgentView:
    labels = segment(frame, thresholds)
    box_base, box_pixels = _box_position(frame, labels, calibration)
    v, u = np.nonzero(labels[::ROPE_STRIDE, ::ROPE_STRIDE] == ROPE)
    u, v = u * ROPE_STRIDE, v * ROPE_STRIDE
    rope = geometry.pixels_to_ground(
        u.astype(float), v.astype(float), frame.intrinsics, calibration.T_base_cam, calibration.ground_plane
    )
    rope = rope[np.all(np.isfinite(rope), axis=1)]
    rope_visible = len(u) * ROPE_STRIDE**2 >= MIN_ROPE_PIXELS
    return AgentView(box_base, box_pixels, rope, rope_visible)


def _box_position(frame: Frame, labels: np.ndarray, calibration: AgentCalibration):
    """The indicator's 3-D centre from its depth pixels; the box's visible top if it is hidden."""
    for label in (INDICATOR, OBJECT):
        v, u = np.nonzero((labels == label) & (frame.depth_m > 0))
        if len(u) >= MIN_BOX_PIXELS:
            pts_cam = geometry.deproject(u.astype(float), v.astype(float), frame.depth_m[v, u], frame.intrinsics)
            pts = geometry.transform(calibration.T_base_cam, pts_cam)
            if label == OBJECT:  # the top face is what sits highest; its centre is above the box's
                pts = pts[pts[:, 2] >= np.percentile(pts[:, 2], 70)]
            return np.median(pts, axis=0), len(u)
    return None, 0
