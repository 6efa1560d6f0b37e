"""The workspace at its exact edges, by hand-built points (no MuJoCo): what is inside on a face, on the
reach sphere and on the inner cylinder (tolerance included), where project() lands, where
clip_segment() stops, which field widening() names, and what each refusal's message says."""

import dataclasses

import numpy as np
import pytest

from app.core.errors import InvalidValue
from app.core.ur5e import REACH_M
from app.core.workspace import UR5E_SHOULDER, Workspace

WS = Workspace()
SHOULDER = np.array(UR5E_SHOULDER)
TOL = 1e-9  # the tolerance every admissibility test allows, inclusive


def admitted(ws: Workspace, p) -> bool:
    """violation() and admits() agree on p; their shared answer."""
    one = ws.violation(np.asarray(p, dtype=float)) is None
    assert bool(ws.admits(np.asarray(p, dtype=float))[0]) == one, p
    return one


def refusal(make) -> InvalidValue:
    with pytest.raises(InvalidValue) as caught:
        make()
    return caught.value


# --- the box, the reach sphere and the inner cylinder, at and just past their edges ----------------

def test_box_faces_and_their_tolerance_are_inside():
    ws = Workspace(box_min=(0.3, -0.3, 0.05), box_max=(0.6, 0.3, 0.4))  # every face within reach
    lo, hi = np.array(ws.box_min), np.array(ws.box_max)
    inner = np.array([0.45, 0.0, 0.2])
    for axis in range(3):
        for face, outward in ((lo, -1.0), (hi, 1.0)):
            p = inner.copy()
            p[axis] = face[axis]
            assert admitted(ws, p), p
            p[axis] = face[axis] + outward * TOL  # exactly at the tolerance: still inside
            assert admitted(ws, p), p
            p[axis] = face[axis] + outward * 1e-6
            assert not admitted(ws, p), p
            assert f"{'xyz'[axis]}=" in ws.violation(p) and "outside the workspace box" in ws.violation(p)


def test_floor_face_is_inside_and_below_it_is_not():
    assert admitted(WS, [0.5, 0.0, 0.0]) and admitted(WS, [0.5, 0.0, -TOL])
    assert not admitted(WS, [0.5, 0.0, -1e-6])


def test_a_point_on_the_reach_sphere_is_inside():
    ws = Workspace(reach=0.6)
    on = SHOULDER + [0.6, 0.0, 0.0]  # exactly 0.6 m from the shoulder
    assert admitted(ws, on)
    assert admitted(ws, SHOULDER + [0.6 + TOL, 0.0, 0.0])  # at the tolerance, inclusive
    beyond = SHOULDER + [0.6 + 1e-6, 0.0, 0.0]
    assert not admitted(ws, beyond)
    assert ws.violation(beyond) == "it is 0.600 m from the shoulder, beyond the reach of 0.600 m"


def test_a_point_on_the_inner_cylinder_is_inside():
    assert admitted(WS, [0.25, 0.0, 0.2]) and admitted(WS, [0.25 - TOL, 0.0, 0.2])
    inside = [0.25 - 1e-6, 0.0, 0.2]
    assert not admitted(WS, inside)
    assert WS.violation(inside) == "it is 0.250 m from the base axis, inside the minimum radius of 0.250 m"


def test_a_segment_that_grazes_the_inner_cylinder_is_admitted_and_one_that_cuts_it_is_not():
    # nearly vertical (0.5 um across) along the cylinder's face
    assert WS.segment_violation([0.25, 0.0, 0.1], [0.25 + 5e-7, 0.0, 0.3]) is None
    for x in (0.25, 0.25 - TOL):  # tangent to the cylinder at (x, 0)
        assert WS.segment_violation([x, -0.3, 0.2], [x, 0.3, 0.2]) is None
    why = WS.segment_violation([0.24, -0.3, 0.2], [0.24, 0.3, 0.2])
    assert why == "the line passes 0.240 m from the base axis, inside the minimum radius of 0.250 m"
    # both ends well outside the cylinder; the closest approach is halfway, at 0.3 m < 0.35 m
    wide = Workspace(min_radius=0.35)
    assert wide.contains([0.3, -0.3, 0.2]) and wide.contains([0.3, 0.3, 0.2])
    assert "passes 0.300 m from the base axis" in wide.segment_violation([0.3, -0.3, 0.2], [0.3, 0.3, 0.2])


def test_a_vertical_segment_is_judged_by_its_ends():
    assert WS.segment_violation([0.3, 0.0, 0.05], [0.3, 0.0, 0.4]) is None
    assert "from the base axis" in WS.segment_violation([0.2, 0.0, 0.05], [0.2, 0.0, 0.4])


# --- project(): inside, and on the nearest face ------------------------------------------------------

def test_project_onto_the_reach_sphere_lands_on_the_nearest_point_just_inside():
    ws = Workspace(reach=0.6)
    direction = np.array([2.0, 1.0, 0.5]) / np.linalg.norm([2.0, 1.0, 0.5])
    p = SHOULDER + 0.8 * direction  # beyond the sphere, inside the box and outside the cylinder
    q = ws.project(p)
    np.testing.assert_allclose(q, SHOULDER + 0.6 * direction, atol=1e-6)
    assert np.linalg.norm(q - SHOULDER) < 0.6  # strictly inside, so rounding cannot refuse it later
    assert ws.contains(q)


def test_project_out_of_the_inner_cylinder_keeps_the_azimuth_and_height():
    for p in ([0.1, 0.05, 0.2], [-0.03, 0.12, 0.3]):
        q = WS.project(np.array(p))
        radius = np.hypot(p[0], p[1])
        np.testing.assert_allclose(q, [p[0] / radius * 0.25, p[1] / radius * 0.25, p[2]], atol=1e-6)
        assert np.hypot(q[0], q[1]) > 0.25 and WS.contains(q)  # strictly outside the cylinder


def test_project_from_the_base_axis_goes_along_x():
    q = WS.project(np.array([0.0, 0.0, 0.2]))
    np.testing.assert_allclose(q, [0.25, 0.0, 0.2], atol=1e-6)
    assert WS.contains(q)


def test_project_into_the_corner_of_a_face_and_the_cylinder_lands_inside_near_it():
    # The push out of the cylinder leaves the box through y = 0.1; the projection alternates to the corner.
    ws = Workspace(box_min=(0.0, -0.85, 0.0), box_max=(0.85, 0.1, 0.45))
    q = ws.project(np.array([0.1, 0.1, 0.2]))
    assert ws.contains(q)
    corner = np.array([np.sqrt(0.25**2 - 0.1**2), 0.1, 0.2])
    np.testing.assert_allclose(q, corner, atol=1e-3)


def test_project_leaves_a_point_on_a_face_or_the_cylinder_where_it_is():
    for p in ([0.25, 0.0, 0.2], [0.5, 0.0, 0.45], [0.5, -0.5, 0.0], [-0.45, 0.3, 0.2], [0.0, -0.25, 0.3]):
        np.testing.assert_array_equal(WS.project(np.array(p)), p)


def test_project_within_the_tolerance_of_the_base_axis_goes_along_x():
    np.testing.assert_allclose(WS.project(np.array([0.0, TOL, 0.2])), [0.25, 0.0, 0.2], atol=1e-6)


def test_project_where_the_push_off_the_cylinder_leaves_the_box_lands_inside():
    # The box ends at y = 0.1 and x = 0: from the base axis's side the push off the cylinder goes along +y,
    # out of the box, and the clip brings it back (the alternating projections stall at (0, 0.1)).
    ws = Workspace(box_min=(0.0, -0.85, 0.0), box_max=(0.85, 0.1, 0.45))
    corner = [np.sqrt(0.25**2 - 0.1**2), 0.1]  # where the cylinder meets the face y = 0.1
    for p in ([-0.3, 1.46, 0.2], [-0.5, 0.5, 0.3], [0.0, 0.3, 0.1]):
        q = ws.project(np.array(p))
        assert ws.contains(q), (p, q)
        np.testing.assert_allclose(q, [*corner, p[2]], atol=1e-6)
    q = ws.project(np.array([-0.3, 1.46, 0.7]))  # above the box too: lands at the top face
    np.testing.assert_allclose(q, [*corner, 0.45], atol=1e-6)
    mirrored = Workspace(box_min=(-0.85, -0.1, 0.0), box_max=(0.0, 0.85, 0.45))
    for p in ([0.3, -1.46, 0.2], [0.5, -0.5, 0.3]):
        q = mirrored.project(np.array(p))
        assert mirrored.contains(q), (p, q)
        np.testing.assert_allclose(q, [-corner[0], -corner[1], p[2]], atol=1e-6)
    transposed = Workspace(box_min=(-0.45, 0.0, 0.0), box_max=(0.1, 0.85, 0.45))  # the face x = 0.1
    q = transposed.project(np.array([1.46, -0.3, 0.2]))
    assert transposed.contains(q)
    np.testing.assert_allclose(q, [corner[1], corner[0], 0.2], atol=1e-6)


def test_project_into_a_thin_ring_between_the_cylinder_and_the_sphere_alternates_until_inside():
    # The push off the cylinder leaves the 0.3 m sphere; it takes tens of alternations to reach the rim
    # where the two meet, at 0.25 m from the axis and sqrt(0.3^2 - 0.25^2) m above the shoulder.
    ws = Workspace(reach=0.3, min_radius=0.25)
    q = ws.project(np.array([0.1, 0.0, 0.4]))
    assert ws.contains(q)
    np.testing.assert_allclose(q, [0.25, 0.0, UR5E_SHOULDER[2] + np.sqrt(0.3**2 - 0.25**2)], atol=1e-4)


# --- clip_segment(): the last of 100 evenly spaced samples before the first refused one --------------

def test_clip_segment_stops_on_the_last_admitted_sample():
    a = np.array([0.5, 0.0, 0.1])
    end = WS.clip_segment(a, np.array([0.5, 0.0, 1.0]))  # samples every 9 mm; the box ends at z = 0.45
    np.testing.assert_allclose(end, [0.5, 0.0, 0.1 + 38 * 0.009], atol=1e-12)  # 0.442; 0.451 is refused
    end = WS.clip_segment(a, np.array([0.5, 0.0, 1.0]), samples=10)  # every 90 mm
    np.testing.assert_allclose(end, [0.5, 0.0, 0.1 + 3 * 0.09], atol=1e-12)


def test_clip_segment_keeps_a_first_sample_that_is_admitted():
    a = np.array([0.5, 0.0, 0.44])
    end = WS.clip_segment(a, np.array([0.5, 0.0, 1.44]))  # samples every 10 mm: 0.45 admitted, 0.46 not
    np.testing.assert_allclose(end, [0.5, 0.0, 0.45], atol=1e-12)


# --- widening(): the field that widens -----------------------------------------------------------------

def test_widening_names_the_field_that_widens_and_tolerates_the_tolerance():
    outer = Workspace(box_min=(-0.4, -0.8, 0.05), box_max=(0.8, 0.8, 0.4), reach=0.8, min_radius=0.25)
    same = {"box_min": outer.box_min, "box_max": outer.box_max, "reach": outer.reach, "min_radius": outer.min_radius}
    assert outer.widening(outer) is None
    at_tolerance = [
        {"box_min": (-0.4 - TOL, -0.8, 0.05)}, {"box_max": (0.8, 0.8 + TOL, 0.4)},
        {"reach": 0.8 + TOL}, {"min_radius": 0.25 - TOL}]
    for change in at_tolerance:
        assert Workspace(**{**same, **change}).widening(outer) is None, change
    cases = [
        ({"box_min": (-0.4, -0.8 - 1e-6, 0.05)}, "box_min", "y = -0.800001 m is below -0.8 m"),
        ({"box_max": (0.8, 0.8, 0.41)}, "box_max", "z = 0.41 m is above 0.4 m"),
        ({"reach": 0.81}, "reach", "0.81 m is above 0.8 m"),
        ({"centre": (0.0, 0.0, 0.2625), "reach": 0.75}, "centre",
         "(0, 0, 0.2625) with reach 0.75 m leaves the reach of 0.8 m around (0, 0, 0.1625)"),
        ({"min_radius": 0.2}, "min_radius", "0.2 m is below 0.25 m"),
    ]
    for change, field, why in cases:
        assert Workspace(**{**same, **change}).widening(outer) == (field, why), change
    # a moved sphere still inside outer's does not widen
    assert Workspace(**{**same, "centre": (0.0, 0.0, 0.2125), "reach": 0.75}).widening(outer) is None


# --- the checks when a workspace is made --------------------------------------------------------------

def test_workspace_is_immutable_once_checked():
    with pytest.raises(dataclasses.FrozenInstanceError):
        WS.reach = 2.0


def test_whole_reach_is_the_reach_cube_above_the_floor():
    whole = Workspace.whole_reach()
    np.testing.assert_allclose(whole.box_min, [-REACH_M, -REACH_M, 0.0])
    np.testing.assert_allclose(whole.box_max, SHOULDER + REACH_M)
    assert whole.min_radius == 0.0 and whole.reach == REACH_M
    assert whole.contains([0.0, 0.0, 0.5])  # over its own base


def test_reach_refusal_says_where_the_sphere_is():
    plain = refusal(lambda: Workspace(reach=0.9))
    assert plain.key == "reach" and plain.why.startswith("0.9 m is beyond") and "around" not in plain.why
    moved = refusal(lambda: Workspace(centre=(0.0, 0.0, 0.2625), reach=0.8))
    assert moved.key == "reach"
    assert moved.why.startswith("0.8 m around (0, 0, 0.2625), 0.100 m from the shoulder, is beyond")
    Workspace(reach=REACH_M + TOL)  # the tolerance, inclusive
    # a centre moved by exactly the tolerance: the refusal says where it is; widening calls it the reach
    nudged = (TOL, 0.0, UR5E_SHOULDER[2])
    assert refusal(lambda: Workspace(centre=nudged, reach=0.851)).why.startswith("0.851 m around (1e-09, 0, 0.1625)")
    assert Workspace(centre=nudged, reach=0.8).widening(Workspace(reach=0.75))[0] == "reach"


def test_a_centre_exactly_at_the_reach_is_not_refused_as_a_centre():
    caught = refusal(lambda: Workspace(centre=(REACH_M, 0.0, UR5E_SHOULDER[2])))
    assert caught.key == "reach"  # the centre itself lies within reach; only its sphere does not
    assert refusal(lambda: Workspace(centre=(REACH_M + 1e-6, 0.0, UR5E_SHOULDER[2]))).key == "centre"


def test_min_radius_refusals():
    assert refusal(lambda: Workspace(min_radius=-0.01)).key == "min_radius"
    equal = refusal(lambda: Workspace(reach=0.5, min_radius=0.5))
    assert equal.key == "min_radius" and equal.why == "0.5 m leaves nothing inside the reach of 0.5 m"
    Workspace(min_radius=0.0)


def test_a_box_raised_off_the_floor_is_allowed():
    assert Workspace(box_min=(-0.45, -0.85, 0.1)).box_min[2] == 0.1
    assert refusal(lambda: Workspace(box_min=(-0.45, -0.85, -0.01))).key == "box_min"


def test_box_beyond_the_reach_names_the_axis_value_and_bound():
    low = refusal(lambda: Workspace(box_min=(-0.86, -0.85, 0.0)))
    assert low.key == "box_min" and low.why.startswith("x = -0.86 m is beyond") and "x >= -0.85 m" in low.why
    high = refusal(lambda: Workspace(box_max=(0.85, 0.85, 1.02)))
    assert high.key == "box_max" and high.why.startswith("z = 1.02 m is beyond") and "z <= 1.0125 m" in high.why
    Workspace(box_min=(-REACH_M, -REACH_M, 0.0), box_max=(REACH_M, REACH_M, 0.45))  # on the bound: allowed


def test_a_box_admissible_only_near_its_centre_is_not_empty():
    # A 1 cm sphere at the centre of a 20 cm box: only the middle point of the 9 x 9 x 9 check grid is in it.
    ws = Workspace(box_min=(0.2, -0.1, 0.1), box_max=(0.4, 0.1, 0.3), centre=(0.3, 0.0, 0.2), reach=0.01,
                   min_radius=0.0)
    assert ws.contains([0.3, 0.0, 0.2])


def test_a_box_with_disjoint_axis_ranges_is_not_empty():
    ws = Workspace(box_min=(0.3, -0.1, 0.0), box_max=(0.5, 0.1, 0.2))
    assert ws.contains([0.4, 0.0, 0.1])


def test_an_empty_workspace_is_refused():
    empty = refusal(lambda: Workspace(box_min=(-0.1, -0.1, 0.0), box_max=(0.1, 0.1, 0.4)))
    assert empty.key == "box_min" and "leave no point to move to" in empty.why


# --- horizontal_reach(): the disc of the reach sphere at a height --------------------------------------

def test_horizontal_reach_is_the_sphere_section():
    ws = Workspace(reach=0.5)
    assert ws.horizontal_reach(UR5E_SHOULDER[2]) == pytest.approx(0.5)
    assert ws.horizontal_reach(UR5E_SHOULDER[2] + 0.3) == pytest.approx(0.4)
    assert ws.horizontal_reach(UR5E_SHOULDER[2] - 0.3) == pytest.approx(0.4)
    assert ws.horizontal_reach(0.9) == 0.0  # above the sphere
    assert WS.horizontal_reach(0.0) == pytest.approx(np.sqrt(REACH_M**2 - UR5E_SHOULDER[2] ** 2))
