"""Where an arm may move: a box in its base frame intersected with a reach sphere around the shoulder.

Shared by the motion guard (which refuses poses) and the policies (which keep their points inside),
so both agree on what is feasible. Both sets are convex, so a straight move between two admissible
points never leaves them: checking the end points of a linear move is enough.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

UR5E_SHOULDER = np.array([0.0, 0.0, 0.1625])  # d1 of the UR5e DH parameters


@dataclass(frozen=True)
class Workspace:
    box_min: tuple[float, float, float] = (-0.45, -0.85, 0.0)
    box_max: tuple[float, float, float] = (0.85, 0.85, 0.45)  # tool-down reach ends near 0.5 m up
    reach: float = 0.85  # UR5e datasheet reach from the shoulder
    centre: tuple[float, float, float] = tuple(UR5E_SHOULDER)

    def violation(self, p: np.ndarray) -> str | None:
        """Why p (base frame) is not admissible, or None when it is."""
        p = np.asarray(p, dtype=float)
        lo, hi = np.array(self.box_min), np.array(self.box_max)
        for axis, name in enumerate("xyz"):
            if not lo[axis] - 1e-9 <= p[axis] <= hi[axis] + 1e-9:
                return f"{name}={p[axis]:.3f} m is outside the workspace box [{lo[axis]:.3f}, {hi[axis]:.3f}]"
        dist = np.linalg.norm(p - np.array(self.centre))
        if dist > self.reach + 1e-9:
            return f"it is {dist:.3f} m from the shoulder, beyond the reach of {self.reach:.3f} m"
        return None

    def contains(self, p: np.ndarray) -> bool:
        return self.violation(p) is None

    def project(self, p: np.ndarray, iterations: int = 50) -> np.ndarray:
        """A point of the workspace near p (alternating projections onto the two convex sets)."""
        q = np.asarray(p, dtype=float).copy()
        centre = np.array(self.centre)
        shrink = self.reach * (1 - 1e-6)
        for _ in range(iterations):
            q = np.clip(q, self.box_min, self.box_max)
            d = q - centre
            n = np.linalg.norm(d)
            if n <= shrink:
                break
            q = centre + d * (shrink / n)
        return q

    def shrunk(self, margin: float) -> "Workspace":
        """The same workspace with the reach reduced by a safety margin."""
        return replace(self, reach=self.reach - margin)

    def horizontal_reach(self, z: float) -> float:
        """Radius of the reachable disc at height z around the base axis."""
        dz = z - self.centre[2]
        return float(np.sqrt(max(self.reach**2 - dz**2, 0.0)))
