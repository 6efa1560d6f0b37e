"""What perception needs to know about one agent's rig: where its camera and base are.

The calibration wizard (a later issue) writes these; in fake mode the simulator's truth fills them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class AgentCalibration:
    T_base_cam: np.ndarray  # camera (OpenCV convention) to the arm's base frame
    T_world_base: np.ndarray  # the arm's base frame to the shared world frame
    # Ground plane in the base frame as (n, d) with n . p + d = 0 and n pointing up.
    ground_plane: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0, 0.0]))
