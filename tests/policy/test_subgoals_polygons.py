"""The subgoal planners' polygon geometry: nearest points in either orientation, regions without repeated
vertices, a region of five sides, the least area that counts as a region, and the planner dispatch.
Expected values are worked out by hand or by the oracles written here, not read from app.policy.subgoals.
"""

import dataclasses

import numpy as np
import pytest

from app.perception.maps import MapConfig, SRPMWindow
from app.policy.subgoals import nearest_in_polygon, plan, plan_gip, plan_lgp

CONFIG = MapConfig()  # a 2 m window of 64 x 64 pixels
W = CONFIG.size
PAPER_SECTOR_SPAN = np.pi / 6  # paper, Section III-E
REACH = 0.85


def shoelace(polygon):
    x, y = np.asarray(polygon, dtype=float).T
    return 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))


def in_triangle(points, box, reach):
    """Apex at the box, base through the origin perpendicular to the box, `reach` to either side."""
    n = np.array([-box[1], box[0]]) / np.linalg.norm(box)
    a, b, c = box, reach * n, -reach * n

    def cross(o, q, r):
        return (q[0] - o[0]) * (r[..., 1] - o[1]) - (q[1] - o[1]) * (r[..., 0] - o[0])

    s = np.stack([cross(a, b, points), cross(b, c, points), cross(c, a, points)], axis=-1)
    return np.all(s >= -1e-9, axis=-1) | np.all(s <= 1e-9, axis=-1)


def in_window(points, box):
    rc = SRPMWindow(box, CONFIG).to_pixel(np.asarray(points, dtype=float).reshape(-1, 2))
    return np.all((rc >= -0.5 - 1e-6) & (rc <= W - 0.5 + 1e-6), axis=1).reshape(np.shape(points)[:-1])


# A 0.5 m square, a 0.6 x 0.4 m right triangle and a sliver along the diagonal (as a narrow sector's
# region is), counter-clockwise; the tests also run them clockwise.
SQUARE = np.array([[2.0, -1.0], [2.5, -1.0], [2.5, -0.5], [2.0, -0.5]])
TRIANGLE = np.array([[0.0, 0.0], [0.6, 0.0], [0.0, 0.4]])
SLIVER = np.array([[0.0, 0.0], [1.0, 1.0], [0.8, 1.0]])
NEAREST = [
    (SQUARE, [2.1, -0.8], [2.1, -0.8]),  # inside: itself
    (SQUARE, [1.5, -0.7], [2.0, -0.7]),  # left of the square: onto the left side
    (SQUARE, [2.3, -2.0], [2.3, -1.0]),  # below: onto the bottom side
    (SQUARE, [3.0, 0.0], [2.5, -0.5]),  # beyond a corner: the corner
    (TRIANGLE, [0.1, 0.1], [0.1, 0.1]),
    (TRIANGLE, [0.5, 0.5], [0.3, 0.2]),  # onto the hypotenuse, halfway along it
    (TRIANGLE, [0.3, -0.2], [0.3, 0.0]),
    (TRIANGLE, [-0.2, 0.6], [0.0, 0.4]),
    (SLIVER, [0.6, 2.0 / 3.0], [0.6, 2.0 / 3.0]),  # its centroid
    (SLIVER, [1.0, 0.0], [0.5, 0.5]),
    (SLIVER, [2.0, 2.0], [1.0, 1.0]),
]


@pytest.mark.parametrize("clockwise", [False, True], ids=["ccw", "cw"])
@pytest.mark.parametrize(("polygon", "p", "expected"), NEAREST)
def test_nearest_point_of_a_small_polygon_in_either_orientation(polygon, p, expected, clockwise):
    vertices = polygon[::-1] if clockwise else polygon
    np.testing.assert_allclose(nearest_in_polygon(vertices, np.array(p)), expected, atol=1e-12)


REGION_CASES = [  # (box, target): sector inside the triangle, cut by it, missing it, target at the agent
    ((3.0, 0.0), (2.2, 0.4)), ((2.0, 1.0), (-1.0, -0.5)), ((2.0, -1.5), (0.5, 0.0)),
    ((3.0, 0.0), (2.5, 2.0)), ((1.5, 0.0), (0.0, 0.0)), ((1.5, 0.0), (-3.0, 1.0)), ((-1.2, 2.0), (0.3, -0.4)),
]


@pytest.mark.parametrize(("box", "target"), REGION_CASES)
def test_gip_region_has_no_repeated_vertex(box, target):
    # Every region starts at the box, on both sector edges: a clip that adds the box again where an edge
    # leaves through it would list it twice.
    region = plan_gip(SRPMWindow(np.array(box), CONFIG), np.array(target), REACH).region
    gaps = np.linalg.norm(np.roll(region, -1, axis=0) - region, axis=1)
    assert len(region) >= 3 and gaps.min() > 1e-6


def test_gip_target_at_the_box_gives_window_and_triangle_of_a_long_arm():
    # A 1.5 m reach from a box 2.5 m behind the agent: the triangle is wider than the window, whose two
    # far corners lie inside it, so the region has five vertices. With the target at the box there is no
    # sector: the region is the whole triangle inside the window, and the subgoal the box.
    box, reach = np.array([-2.5, 0.0]), 1.5
    goal = plan_gip(SRPMWindow(box, CONFIG), box, reach)
    np.testing.assert_allclose(goal.point, box, atol=1e-12)
    assert len(goal.region) == 5
    centres = SRPMWindow(box, CONFIG).pixel_grid_xy()
    expected = in_window(centres, box) & in_triangle(centres, box, reach)
    np.testing.assert_array_equal(goal.mask, expected)
    rows, cols = np.meshgrid(np.linspace(-0.5, W - 0.5, 401), np.linspace(-0.5, W - 0.5, 401))
    grid = SRPMWindow(box, CONFIG).to_xy(np.column_stack([rows.ravel(), cols.ravel()]))
    inside = in_triangle(grid, box, reach)
    assert shoelace(goal.region) == pytest.approx(inside.mean() * CONFIG.srpm_window_m**2, rel=0.01)


def grazing_target(overlap_rad):
    """A target whose sector overlaps the easy-reach triangle of a box 3 m ahead by overlap_rad at the apex:
    the sector's lower edge lies that much below the triangle's upper side (164.2 degrees from +x)."""
    side = np.pi - np.arctan2(REACH, 3.0)
    bisector = side - PAPER_SECTOR_SPAN / 2 + overlap_rad
    return np.array([3.0, 0.0]) + 10.0 * np.array([np.cos(bisector), np.sin(bisector)])


def test_gip_sector_overlap_of_a_sliver_is_a_region():
    box = np.array([3.0, 0.0])
    goal = plan_gip(SRPMWindow(box, CONFIG), grazing_target(1e-7), REACH)
    # A wedge of 1e-7 rad from the box to the window's far edge, about 1.98 m away: 2.1e-7 m^2.
    assert shoelace(goal.region) == pytest.approx(0.5 * (63.5 * CONFIG.srpm_window_m / W) ** 2 * 1e-7 /
                                                  np.cos(np.arctan2(REACH, 3.0)) ** 2, rel=0.01)
    assert goal.mask.sum() < 5  # hardly a pixel centre inside: the sliver, not the triangle


def test_gip_sector_overlap_under_1e_8_square_metres_counts_as_missing_the_triangle():
    box = np.array([3.0, 0.0])
    goal = plan_gip(SRPMWindow(box, CONFIG), grazing_target(4e-9), REACH)  # a wedge of about 8.5e-9 m^2
    centres = SRPMWindow(box, CONFIG).pixel_grid_xy()
    expected = in_window(centres, box) & in_triangle(centres, box, REACH)
    expected[np.unravel_index(np.argmin(np.linalg.norm(centres - goal.point, axis=-1)), (W, W))] = True
    np.testing.assert_array_equal(goal.mask, expected)  # the whole triangle inside the window
    assert shoelace(goal.region) > 0.5


def test_plan_dispatches_names_built_at_run_time():
    # Names from a command line or a settings file are new string objects, not the interned literals.
    box, target = np.array([3.0, 0.0]), np.array([-2.0, 1.5])
    window = SRPMWindow(box, CONFIG)
    lgp = plan("".join(["l", "g", "p"]), window, target, REACH)  # noqa: FLY002 - a new string object
    np.testing.assert_allclose(lgp.point, plan_lgp(window, target).point)
    assert lgp.mask.all()
    gip = plan("".join(["g", "i", "p"]), window, target, REACH)  # noqa: FLY002 - a new string object
    np.testing.assert_allclose(gip.point, plan_gip(window, target, REACH).point)
    assert not gip.mask.all()


@pytest.mark.parametrize("name", ["", "astar", "gipx", "h", "lgq", "straight"])
def test_plan_refuses_unknown_names_on_either_side_of_the_known_ones(name):
    with pytest.raises(ValueError, match="unknown subgoal planner"):
        plan(name, SRPMWindow(np.array([3.0, 0.0]), CONFIG), np.array([2.0, 0.0]), REACH)


@pytest.mark.parametrize("planner", [plan_lgp, lambda w, t: plan_gip(w, t, REACH)], ids=["lgp", "gip"])
def test_planners_take_a_3d_target_by_its_x_and_y(planner):
    window = SRPMWindow(np.array([2.0, 1.0]), CONFIG)
    flat = planner(window, np.array([-1.0, -0.5]))
    raised = planner(window, np.array([-1.0, -0.5, 0.8]))
    np.testing.assert_allclose(raised.point, flat.point)
    np.testing.assert_array_equal(raised.mask, flat.mask)


def test_subgoal_is_immutable():
    goal = plan_lgp(SRPMWindow(np.array([3.0, 0.0]), CONFIG), np.array([2.2, 0.4]))
    with pytest.raises(dataclasses.FrozenInstanceError):
        goal.point = np.zeros(2)
