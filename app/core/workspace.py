"""Where an arm may move, in its base frame: a box, a reach sphere around the shoulder, and no
closer to the base axis than a minimum radius (the arm cannot put its tool over its own base).

Shared by the motion guard (which refuses moves) and the policies (which keep their points and
lines inside), so both agree on what is feasible. The box and the sphere are convex; the inner
cylinder is not, so a straight move is checked over its whole length, not only at its ends.

Every Workspace is checked when it is made (`_check`, one list of its fields): no file, flag or
caller gets one that reaches beyond the UR5e (a reach sphere outside the arm's, a box past it or below
the floor), nor an inverted, empty or otherwise meaningless one; `widening` says whether one workspace
asks for more than another (an agent's limits may only tighten its calibrated workspace).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from app.core import checks
from app.core.errors import InvalidValue
from app.core.ur5e import REACH_M

UR5E_SHOULDER = (0.0, 0.0, 0.1625)  # d1 of the UR5e DH parameters


@dataclass(frozen=True)
class Workspace:
    box_min: tuple[float, float, float] = (-0.45, -0.85, 0.0)
    box_max: tuple[float, float, float] = (0.85, 0.85, 0.45)  # tool-down reach ends near 0.5 m up
    reach: float = REACH_M  # from the shoulder
    min_radius: float = 0.25  # from the base axis
    centre: tuple[float, float, float] = UR5E_SHOULDER

    def __post_init__(self):
        self._check()

    def _check(self) -> None:
        """Every field, in order; the first bad one is an InvalidValue naming it, its value and the bound."""
        for name in ("box_min", "box_max", "centre"):
            object.__setattr__(self, name, checks.point(name, getattr(self, name)))
        shoulder = np.array(UR5E_SHOULDER)
        offset = float(np.linalg.norm(np.array(self.centre) - shoulder))
        if offset > REACH_M:
            raise InvalidValue("centre", f"{_xyz(self.centre)} is {offset:.3f} m from the UR5e's shoulder "
                                         f"{_xyz(UR5E_SHOULDER)}, beyond its reach of {REACH_M} m")
        reach = checks.in_range("reach", self.reach, "m", above=0.0)
        if offset + reach > REACH_M + 1e-9:
            where = "" if offset < 1e-9 else f" around {_xyz(self.centre)}, {offset:.3f} m from the shoulder,"
            raise InvalidValue("reach", f"{reach:g} m{where} is beyond the UR5e's reach of {REACH_M} m from its "
                                        "shoulder (datasheet)")
        min_radius = checks.in_range("min_radius", self.min_radius, "m", at_least=0.0)
        if min_radius >= reach:
            raise InvalidValue("min_radius", f"{min_radius:g} m leaves nothing inside the reach of {reach:g} m")
        object.__setattr__(self, "reach", reach)
        object.__setattr__(self, "min_radius", min_radius)
        lo, hi = np.array(self.box_min), np.array(self.box_max)
        for axis, name in enumerate("xyz"):
            if not lo[axis] < hi[axis]:
                raise InvalidValue("box_min", f"{name} = {lo[axis]:g} m is not below box_max {name} = {hi[axis]:g} m:"
                                              " the box is inverted or empty")
        if lo[2] < 0.0:
            raise InvalidValue("box_min", f"z = {lo[2]:g} m is below the floor (z = 0 in the base frame)")
        for key, corner, sign in (("box_min", lo, -1.0), ("box_max", hi, 1.0)):
            for axis, name in enumerate("xyz"):
                bound = shoulder[axis] + sign * REACH_M
                if sign * (corner[axis] - bound) > 1e-9:
                    raise InvalidValue(key, f"{name} = {corner[axis]:g} m is beyond the UR5e's reach ({REACH_M} m "
                                            f"from its shoulder {_xyz(UR5E_SHOULDER)}: {name} "
                                            f"{'>=' if sign < 0 else '<='} {bound:g} m)")
        grid = np.stack(np.meshgrid(*(np.linspace(lo[a], hi[a], 9) for a in range(3)), indexing="ij"), -1)
        if not self.admits(grid.reshape(-1, 3)).any():
            raise InvalidValue("box_min", f"the box {_xyz(self.box_min)} to {_xyz(self.box_max)} m, the reach of "
                                          f"{reach:g} m and the minimum radius of {min_radius:g} m leave no point "
                                          "to move to: the workspace is empty")

    @classmethod
    def whole_reach(cls) -> "Workspace":
        """Everywhere the UR5e reaches above its floor, over its own base included: for a short test
        motion from wherever the arm stands (`deri hw check --move`, UR's home pose among them), never
        for a run."""
        s = np.array(UR5E_SHOULDER)
        return cls(box_min=(s[0] - REACH_M, s[1] - REACH_M, 0.0), box_max=tuple(s + REACH_M), min_radius=0.0)

    def widening(self, outer: "Workspace") -> tuple[str, str] | None:
        """The first field in which this workspace reaches outside `outer`, and how, or None when it lies
        inside `outer` field by field (its box inside outer's box, its reach sphere inside outer's, its
        minimum radius at least outer's): then every point it admits, outer admits too."""
        for axis, name in enumerate("xyz"):
            if self.box_min[axis] < outer.box_min[axis] - 1e-9:
                return "box_min", f"{name} = {self.box_min[axis]:g} m is below {outer.box_min[axis]:g} m"
            if self.box_max[axis] > outer.box_max[axis] + 1e-9:
                return "box_max", f"{name} = {self.box_max[axis]:g} m is above {outer.box_max[axis]:g} m"
        offset = float(np.linalg.norm(np.array(self.centre) - np.array(outer.centre)))
        if offset + self.reach > outer.reach + 1e-9:
            if offset > 1e-9:
                return "centre", (f"{_xyz(self.centre)} with reach {self.reach:g} m leaves the reach of {outer.reach:g} m "
                                  f"around {_xyz(outer.centre)}")
            return "reach", f"{self.reach:g} m is above {outer.reach:g} m"
        if self.min_radius < outer.min_radius - 1e-9:
            return "min_radius", f"{self.min_radius:g} m is below {outer.min_radius:g} m"
        return None

    def violation(self, p: np.ndarray) -> str | None:
        """Why p is not admissible, or None when it is."""
        p = np.asarray(p, dtype=float)
        lo, hi = np.array(self.box_min), np.array(self.box_max)
        for axis, name in enumerate("xyz"):
            if not lo[axis] - 1e-9 <= p[axis] <= hi[axis] + 1e-9:
                return f"{name}={p[axis]:.3f} m is outside the workspace box [{lo[axis]:.3f}, {hi[axis]:.3f}]"
        dist = np.linalg.norm(p - np.array(self.centre))
        if dist > self.reach + 1e-9:
            return f"it is {dist:.3f} m from the shoulder, beyond the reach of {self.reach:.3f} m"
        radius = np.hypot(p[0], p[1])
        if radius < self.min_radius - 1e-9:
            return f"it is {radius:.3f} m from the base axis, inside the minimum radius of {self.min_radius:.3f} m"
        return None

    def segment_violation(self, a: np.ndarray, b: np.ndarray) -> str | None:
        """Why the straight line a -> b is not admissible, or None when it is."""
        why = self.violation(b) or self.violation(a)
        if why is not None:
            return why
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        d = b[:2] - a[:2]
        t = 0.0 if d @ d < 1e-12 else float(np.clip(-(a[:2] @ d) / (d @ d), 0.0, 1.0))
        radius = float(np.linalg.norm(a[:2] + t * d))
        if radius < self.min_radius - 1e-9:
            return (f"the line passes {radius:.3f} m from the base axis, inside the minimum radius of "
                    f"{self.min_radius:.3f} m")
        return None

    def contains(self, p: np.ndarray) -> bool:
        return self.violation(p) is None

    def project(self, p: np.ndarray, iterations: int = 50) -> np.ndarray:
        """An admissible point near p: alternating projections onto the three sets and, where they stall
        (a box face near the base axis that the push off the inner cylinder leaves), the nearest point
        where the cylinder meets a box face. Callers still check it: the motion guard refuses any other."""
        q = np.asarray(p, dtype=float).copy()
        centre = np.array(self.centre)
        shrink = self.reach * (1 - 1e-6)
        for _ in range(iterations):
            q = np.clip(q, self.box_min, self.box_max)
            d = q - centre
            n = np.linalg.norm(d)
            if n > shrink:
                q = centre + d * (shrink / n)
            radius = np.hypot(q[0], q[1])
            if radius < self.min_radius:
                direction = q[:2] / radius if radius > 1e-9 else np.array([1.0, 0.0])
                q[:2] = direction * self.min_radius * (1 + 1e-6)
            if self.contains(q):
                break
        if not self.contains(q):  # stalled where the push off the cylinder leaves the box (a face near the axis)
            q = self._around_the_cylinder(np.asarray(p, dtype=float), q)
        return q

    def _around_the_cylinder(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The admissible point nearest p among those at q's height where the inner cylinder (widened by
        the push's margin) meets a vertical box face; q when none is. (The box's vertical edges never
        come nearer: q lies inside the cylinder, so the arc of it inside the box is closer.)"""
        r = self.min_radius * (1 + 1e-6)
        candidates = []
        for axis in (0, 1):
            for face in (self.box_min[axis], self.box_max[axis]):
                if abs(face) <= r:
                    for sign in (-1.0, 1.0):
                        along = sign * np.sqrt(r * r - face * face)
                        x, y = (face, along) if axis == 0 else (along, face)
                        candidates.append(np.array([x, y, q[2]]))
        admitted = [c for c in candidates if self.contains(c)]
        return min(admitted, key=lambda c: float(np.linalg.norm(c - p))) if admitted else q

    def admits(self, points: np.ndarray) -> np.ndarray:
        """Per row of `points` (N x 3), whether violation() would pass it: the same tests, all at once."""
        p = np.atleast_2d(np.asarray(points, dtype=float))
        inside = np.all((np.array(self.box_min) - 1e-9 <= p) & (p <= np.array(self.box_max) + 1e-9), axis=1)
        d = p - np.array(self.centre)
        in_reach = np.sqrt(np.einsum("ij,ij->i", d, d)) <= self.reach + 1e-9
        return inside & in_reach & (np.hypot(p[:, 0], p[:, 1]) >= self.min_radius - 1e-9)

    def clip_segment(self, a: np.ndarray, b: np.ndarray, samples: int = 100) -> np.ndarray:
        """The furthest point towards b that a straight move from a (admissible) can reach: the last of
        `samples` evenly spaced points before the first the workspace does not admit."""
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        points = a + np.linspace(0.0, 1.0, samples + 1)[1:, None] * (b - a)
        refused = np.flatnonzero(~self.admits(points))
        reached = len(points) if len(refused) == 0 else refused[0]
        return points[reached - 1] if reached > 0 else a

    def shrunk(self, margin: float) -> "Workspace":
        """The same workspace with the reach reduced by a safety margin."""
        return replace(self, reach=self.reach - margin)

    def horizontal_reach(self, z: float) -> float:
        """Radius of the reachable disc at height z around the base axis."""
        dz = z - self.centre[2]
        return float(np.sqrt(max(self.reach**2 - dz**2, 0.0)))


def _xyz(p) -> str:
    return "(" + ", ".join(f"{float(v):g}" for v in p) + ")"
