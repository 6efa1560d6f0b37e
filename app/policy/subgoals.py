"""Subgoal planners (paper, Section III-E): a local target inside the S-RPM window for one agent.

Everything is in the agent's base frame, metres; the agent stands at the base origin.

The S-RPM window is app/perception/maps.SRPMWindow: a square with the box in the middle of its right
edge (in the centre of the right-most column's middle pixel) and its leftward axis pointing from the
box towards the agent's base. Ropes only pull, so every outcome an agent can cause lies on that side
of the box. The planners take the window itself, so their region and its pixels agree with p.

LGP: the target when it is inside the window, else where the box-to-target segment leaves the
window (the box itself when the target lies behind the box, seen from the agent). Its region is the
whole window.

GIP: the intersection of two areas, inside the window, and the point of it nearest the target.
- The easy-reach triangle. Our reading of "a base perpendicular to the line segment between the
  agent and the rigid object ... twice the maximum reaching length": the apex is at the box and the
  base is centred on the agent's base, perpendicular to the agent-box line, `reach` to either side.
  Pulling the rope towards any point of the arm's reach moves the box into that triangle.
- The target tolerance sector: apex at the box, bisector along box -> target, span pi/6, unbounded.
All three are convex, so the region is a convex polygon: the window square clipped by the five
half-planes. The paper does not say what happens when the sector misses the triangle, which is
common: from a box 3 m away the triangle's apex angle is only +-16 degrees. Then the region is the
triangle inside the window, and the subgoal its point nearest the target: the most this agent can
do towards it (a sideways pull, which another agent's pull can complete). When the target lies
behind the box, seen from the agent, that point is the box itself: nothing this agent does helps.

The region's mask (w x w bool, the pixels whose centres lie inside) masks the S-RPM and DPN's
predicted outcome maps (Fig. 2 of the paper). The subgoal's own pixel is always set, so the S-RPM
blob at the subgoal survives masking.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SECTOR_SPAN = np.pi / 6  # GIP's target tolerance sector
_EPS = 1e-9


@dataclass(frozen=True)
class Subgoal:
    point: np.ndarray  # (2,) base-frame x, y
    mask: np.ndarray  # (w, w) bool over the S-RPM window
    region: np.ndarray  # (K, 2) the region's polygon, base frame (K = 0 when it has no area)


def window_polygon(window) -> np.ndarray:
    """The window's outline (its outer pixel edges), base frame, for a maps.SRPMWindow."""
    lo, hi = -0.5, window.size - 0.5
    return window.to_xy(np.array([[lo, lo], [lo, hi], [hi, hi], [hi, lo]]))


def _halfplanes_triangle(box_xy, reach):
    """Apex at the box, base through the agent's base origin, `reach` to either side of it."""
    box_xy = np.asarray(box_xy, dtype=float)
    n = np.array([-box_xy[1], box_xy[0]]) / max(float(np.linalg.norm(box_xy)), _EPS)
    return _halfplanes_polygon(np.array([box_xy, reach * n, -reach * n]))


def _halfplanes_sector(box_xy, target_xy, span):
    """The sector's two bounding half-planes through the box (a convex sector: span < pi)."""
    d = np.asarray(target_xy, dtype=float) - box_xy
    bisector = np.arctan2(d[1], d[0])
    normals, offsets = [], []
    for edge, sign in ((bisector + span / 2, 1.0), (bisector - span / 2, -1.0)):
        direction = np.array([np.cos(edge), np.sin(edge)])
        outward = sign * np.array([-direction[1], direction[0]])  # points away from the bisector
        normals.append(outward)
        offsets.append(outward @ box_xy)
    return np.array(normals), np.array(offsets)


def _halfplanes_polygon(vertices):
    """The half-planes of a convex polygon given in either orientation."""
    v = np.asarray(vertices, dtype=float)
    edges = np.roll(v, -1, axis=0) - v
    area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
    outward = np.column_stack([edges[:, 1], -edges[:, 0]]) * (1.0 if area2 > 0 else -1.0)
    return outward, np.einsum("ij,ij->i", outward, v)


def _clip(polygon: np.ndarray, normal: np.ndarray, offset: float) -> np.ndarray:
    """Sutherland-Hodgman: the part of a convex polygon with normal @ p <= offset."""
    out = []
    k = len(polygon)
    for i in range(k):
        p, q = polygon[i], polygon[(i + 1) % k]
        fp, fq = normal @ p - offset, normal @ q - offset
        if fp <= _EPS:
            out.append(p)
        if (fp < -_EPS and fq > _EPS) or (fp > _EPS and fq < -_EPS):
            out.append(p + (q - p) * (fp / (fp - fq)))
    return np.array(out).reshape(-1, 2)


def _area(polygon: np.ndarray) -> float:
    if len(polygon) < 3:
        return 0.0
    x, y = polygon[:, 0], polygon[:, 1]
    return 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


def nearest_in_polygon(polygon: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The point of a convex polygon (with area) nearest to p: p itself when it is inside."""
    p = np.asarray(p, dtype=float)
    normals, offsets = _halfplanes_polygon(polygon)
    if np.all(normals @ p <= offsets + _EPS):
        return p.copy()
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), _EPS), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return closest[np.argmin(np.linalg.norm(closest - p, axis=1))]


def _inside(points: np.ndarray, normals: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    return np.all(points @ normals.T <= offsets + _EPS, axis=-1)


def _mask(pixel_xy: np.ndarray, normals, offsets, subgoal: np.ndarray) -> np.ndarray:
    mask = _inside(pixel_xy, normals, offsets)
    mask.flat[np.argmin(np.sum((pixel_xy - subgoal) ** 2, axis=-1))] = True
    return mask


def plan_lgp(window, target_xy) -> Subgoal:
    """Linear greedy planner in a maps.SRPMWindow (its box is the object's position)."""
    box_xy, target_xy = window.box_xy, np.asarray(target_xy, dtype=float)[:2]
    polygon = window_polygon(window)
    normals, offsets = _halfplanes_polygon(polygon)
    # Liang-Barsky: the largest s in [0, 1] with box + s (target - box) inside every half-plane.
    d = target_xy - box_xy
    s = 1.0
    for normal, offset in zip(normals, offsets):
        rate, slack = normal @ d, offset - normal @ box_xy
        if rate > _EPS:
            s = min(s, max(slack, 0.0) / rate)
    return Subgoal(box_xy + s * d, np.ones((window.size, window.size), dtype=bool), polygon)


def plan_gip(window, target_xy, reach: float, span: float = SECTOR_SPAN) -> Subgoal:
    """Geometric intersection planner; `reach` is the arm's maximum reach (the triangle's half-base)."""
    box_xy, target_xy = window.box_xy, np.asarray(target_xy, dtype=float)[:2]
    outline = window_polygon(window)
    reachable = [_halfplanes_polygon(outline), _halfplanes_triangle(box_xy, reach)]
    region = _region(outline, reachable + ([_halfplanes_sector(box_xy, target_xy, span)]
                                           if np.linalg.norm(target_xy - box_xy) > _EPS else []))
    if region is None:  # the sector misses the triangle: the best the easy-reach area offers
        region = _region(outline, reachable)
    polygon, normals, offsets = region
    point = nearest_in_polygon(polygon, target_xy)
    return Subgoal(point, _mask(window.pixel_grid_xy(), normals, offsets, point), polygon)


def _region(outline: np.ndarray, planes: list) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The window outline clipped by the half-planes after its own, with all of them; None without area."""
    normals = np.concatenate([n for n, _ in planes])
    offsets = np.concatenate([o for _, o in planes])
    polygon = outline
    for normal, offset in zip(normals[4:], offsets[4:]):
        polygon = _clip(polygon, normal, offset)
    return (polygon, normals, offsets) if _area(polygon) >= 1e-8 else None


PLANNERS = ("gip", "lgp")


def plan(planner: str, window, target_xy, reach: float) -> Subgoal:
    if planner == "gip":
        return plan_gip(window, target_xy, reach)
    if planner == "lgp":
        return plan_lgp(window, target_xy)
    raise ValueError(f"unknown subgoal planner {planner!r}; valid: {', '.join(PLANNERS)}")
