"""LGP and GIP on hand-built geometry, checked against membership tests written independently here."""

import numpy as np
import pytest

from app.policy.subgoals import SECTOR_SPAN, plan, plan_gip, plan_lgp, window_corners

SIDE, REACH, W = 2.0, 0.85, 64
BOX = np.array([3.0, 0.0])  # agent at the origin, box 3 m ahead: the window spans x in [1, 3], y in [-1, 1]


def pixel_centres(box, side=SIDE, w=W):
    """Centres of the window's pixels: rows along n, columns from the left edge to the box (right)."""
    u = -box / np.linalg.norm(box)
    n = np.array([-u[1], u[0]])
    cell = side / w
    along = side - (np.arange(w) + 0.5) * cell  # column c: distance left of the box
    across = (np.arange(w) + 0.5) * cell - side / 2
    return box + along[None, :, None] * u + across[:, None, None] * n


def in_window(p, box):
    u = -box / np.linalg.norm(box)
    n = np.array([-u[1], u[0]])
    a, b = (p - box) @ u, (p - box) @ n
    return (a >= -1e-9) & (a <= SIDE + 1e-9) & (np.abs(b) <= SIDE / 2 + 1e-9)


def in_sector(p, box, target):
    d = p - box
    goal = (target - box) / np.linalg.norm(target - box)
    cos = (d @ goal) / np.maximum(np.linalg.norm(d, axis=-1), 1e-12)
    return (cos >= np.cos(SECTOR_SPAN / 2) - 1e-9) | (np.linalg.norm(d, axis=-1) < 1e-9)


def in_triangle(p, box):
    n = np.array([-box[1], box[0]]) / np.linalg.norm(box)
    a, b, c = box, REACH * n, -REACH * n

    def cross(o, q, r):
        return (q[0] - o[0]) * (r[..., 1] - o[1]) - (q[1] - o[1]) * (r[..., 0] - o[0])

    s = np.stack([cross(a, b, p), cross(b, c, p), cross(c, a, p)], axis=-1)
    return np.all(s >= -1e-9, axis=-1) | np.all(s <= 1e-9, axis=-1)


def test_lgp_target_inside_the_window_is_the_subgoal():
    target = np.array([2.2, 0.4])
    goal = plan_lgp(BOX, target, SIDE, pixel_centres(BOX))
    np.testing.assert_allclose(goal.point, target)
    assert goal.mask.shape == (W, W) and goal.mask.all()


def test_lgp_far_target_gives_the_window_edge_on_the_segment():
    target = np.array([-2.0, 1.5])  # behind the agent, far outside the window
    goal = plan_lgp(BOX, target, SIDE, pixel_centres(BOX))
    d = target - BOX
    s = (goal.point - BOX) @ d / (d @ d)
    np.testing.assert_allclose(BOX + s * d, goal.point, atol=1e-9)  # on the segment
    assert 0 < s < 1
    # on the edge: inside, and any step further along the segment leaves the window
    assert in_window(goal.point, BOX)
    assert not in_window(goal.point + 1e-3 * d / np.linalg.norm(d), BOX)
    # here the segment leaves through the left edge x = 1, at y = 1.5 * 2 / 5
    np.testing.assert_allclose(goal.point, [1.0, 0.6])
    side_exit = plan_lgp(BOX, np.array([1.5, 3.0]), SIDE, pixel_centres(BOX))  # through the top, y = 1
    np.testing.assert_allclose(side_exit.point, [2.5, 1.0])


def test_lgp_target_behind_the_box_gives_the_box():
    goal = plan_lgp(BOX, np.array([5.0, 0.5]), SIDE, pixel_centres(BOX))
    np.testing.assert_allclose(goal.point, BOX)


def test_gip_subgoal_is_the_nearest_point_of_triangle_sector_and_window():
    box = np.array([2.0, 1.0])
    target = np.array([-1.0, -0.5])  # far, roughly towards the agent
    goal = plan_gip(box, target, SIDE, REACH, pixel_centres(box))
    p = goal.point
    assert in_window(p, box) and in_triangle(p, box) and in_sector(p, box, target)
    # brute force over a fine grid of the window
    u = -box / np.linalg.norm(box)
    n = np.array([-u[1], u[0]])
    a, b = np.meshgrid(np.linspace(0, SIDE, 401), np.linspace(-SIDE / 2, SIDE / 2, 401))
    grid = box + a[..., None] * u + b[..., None] * n
    ok = in_triangle(grid, box) & in_sector(grid, box, target)
    best = np.min(np.linalg.norm(grid[ok] - target, axis=1))
    assert np.linalg.norm(p - target) <= best + 1e-9
    assert np.linalg.norm(p - target) >= best - 2 * SIDE / 400  # and no nearer point was missed
    assert len(goal.region) >= 3


def test_gip_target_inside_the_region_is_the_subgoal():
    target = np.array([2.3, 0.05])  # 0.7 m towards the agent, almost on the axis
    goal = plan_gip(BOX, target, SIDE, REACH, pixel_centres(BOX))
    np.testing.assert_allclose(goal.point, target)


def test_gip_mask_is_the_region_over_pixel_centres():
    box = np.array([2.0, -1.5])
    target = np.array([0.5, 0.0])
    centres = pixel_centres(box)
    goal = plan_gip(box, target, SIDE, REACH, centres)
    expected = in_window(centres, box) & in_triangle(centres, box) & in_sector(centres, box, target)
    nearest = np.unravel_index(np.argmin(np.linalg.norm(centres - goal.point, axis=-1)), (W, W))
    expected[nearest] = True  # the subgoal's pixel is always kept
    assert expected.sum() > 20
    np.testing.assert_array_equal(goal.mask, expected)
    assert not goal.mask.all()


def test_gip_target_away_from_the_agent_gives_the_box_and_an_empty_mask():
    goal = plan_gip(BOX, np.array([6.0, 0.0]), SIDE, REACH, pixel_centres(BOX))
    np.testing.assert_allclose(goal.point, BOX)
    assert not goal.mask.any() and len(goal.region) == 0


def test_window_corners_put_the_box_mid_right_edge():
    corners = window_corners(BOX, SIDE)
    np.testing.assert_allclose(corners.mean(axis=0), [2.0, 0.0])
    np.testing.assert_allclose((corners[0] + corners[1]) / 2, BOX)


def test_unknown_planner_names_the_valid_ones():
    with pytest.raises(ValueError, match="gip, lgp"):
        plan("straight", BOX, BOX, SIDE, REACH, pixel_centres(BOX))
