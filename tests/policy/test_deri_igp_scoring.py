"""The thresholds of the selection (app/policy/deri_igp/scoring.py, steps 5 to 9) on hand-built outcome
maps, each case built exactly at its boundary where the boundary's side is the behaviour: a reading is
taken once, then the one free quantity (the box's distance, the success distance, the look-ahead's
pull length) is set, to the last bit, so that the comparison is an equality."""

import numpy as np
import pytest

from app.perception.maps import MapConfig, SRPMWindow
from app.policy.deri_igp.options import DEAD_END_MARGIN_M
from app.policy.deri_igp.rope_geometry import PullReach, Tether
from app.policy.deri_igp.scoring import score_outcomes
from app.policy.subgoals import plan_gip, plan_lgp

W = MapConfig().size
BOX_XY, TARGET = np.array([3.0, 0.0]), np.array([1.0, 0.0])  # one agent at the origin, base frame = world
ORIGIN = np.zeros(2)
EYE = np.eye(4)


def _window(box=BOX_XY) -> SRPMWindow:
    return SRPMWindow(np.asarray(box, dtype=float), MapConfig())


def _maps(win: SRPMWindow, points) -> np.ndarray:
    return np.stack([win.blob(np.asarray(p, dtype=float)[None]) for p in points])


def _solve(f, goal: float, x: float, rising: bool) -> float:
    """x near the start at which f (rising or falling in x) is `goal` to the last bit: walked to where f
    crosses `goal`, then the floats about the crossing tried one by one (rounding makes f jitter there)."""
    def step(x, up):
        return float(np.nextafter(x, np.inf if up else -np.inf))

    up = (f(x) < goal) == rising
    for _ in range(100_000):
        if f(x) == goal:
            return x
        if ((f(x) < goal) == rising) != up:
            break
        x = step(x, up)
    below = above = x
    for _ in range(2000):
        below, above = step(below, False), step(above, True)
        for candidate in (below, above):
            if f(candidate) == goal:
                return candidate
    raise AssertionError(f"no x near {x} gives exactly {goal}")


# -- step 5: which reading a candidate competes on ----------------------------------------------------


def test_a_reading_is_in_region_when_its_masked_peak_is_at_least_half_the_unmasked_one():
    win = _window()
    maps = np.zeros((5, W, W))
    masks = np.zeros((5, W, W), dtype=bool)
    masks[:4, :, W // 2:] = True  # the region: the window's half nearer the box
    outside, inside = (10, 10), (10, 40)
    maps[0][outside], maps[0][inside] = 0.5, 0.25  # exactly half: in
    maps[1][outside], maps[1][inside] = 0.4, 0.15  # less than half (0.2): out
    maps[2][outside], maps[2][inside] = 0.4, 0.25  # more than half: in
    # maps[3] is empty: no peak to compare, out, though its region is not empty
    maps[4][inside] = 0.5  # an empty region: out
    result = score_outcomes(maps, masks, [win] * 5, [EYE] * 5, TARGET, BOX_XY)
    assert list(result.in_region) == [True, False, True, False, False]


def test_readings_are_ground_points_of_each_agents_base_frame_put_in_the_world():
    # a base tilted 0.1 rad about its x axis, 1 m along x and 2 m back along y, 0.3 m up
    a = 0.1
    T = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, np.cos(a), -np.sin(a), -2.0], [0.0, np.sin(a), np.cos(a), 0.3],
                  [0.0, 0.0, 0.0, 1.0]])
    win = _window()
    landing = win.to_xy(np.array([[20.0, 40.0]]))[0]  # a cell's centre, base frame
    result = score_outcomes(_maps(win, [landing]), np.zeros((1, W, W), dtype=bool), [win], [T], ORIGIN,
                            (T @ [*BOX_XY, 0.0, 1.0])[:2])
    np.testing.assert_allclose(result.rc[0], [20.0, 40.0], atol=1e-9)
    np.testing.assert_allclose(result.world[0], [landing[0] + 1.0, landing[1] * np.cos(a) - 2.0], atol=1e-9)


def test_progress_of_exactly_a_pixel_is_no_progress():
    win = _window()
    maps, masks = _maps(win, [[2.5, 0.0]]), np.ones((1, W, W), dtype=bool)
    reading = score_outcomes(maps, masks, [win], [EYE], ORIGIN, BOX_XY)
    assert reading.on_region  # 2.5 m from the target, the box 3 m
    d = float(np.linalg.norm(reading.world - ORIGIN, axis=1)[0])
    # the box's distance set to the reading's plus exactly a pixel (the window stays where it is)
    x = _solve(lambda x: float(np.linalg.norm(np.array([x, 0.0]) - ORIGIN)) - win.resolution, d, d + win.resolution,
               rising=True)
    assert not score_outcomes(maps, masks, [win], [EYE], ORIGIN, np.array([x, 0.0])).on_region
    assert score_outcomes(maps, masks, [win], [EYE], ORIGIN, np.array([np.nextafter(x, np.inf), 0.0])).on_region


# -- step 6: the rope and tether guards -----------------------------------------------------------------

# a grasp band 0.4-0.6 m ahead of the agent, 0.3 m to either side of its axis
BAND = np.array([[x, y] for x in np.arange(0.4, 0.61, 0.03) for y in np.arange(-0.3, 0.31, 0.03)])
ASIDE_PULL = np.array([-0.3, -0.7])  # a pull that leaves the rope from it to (2, 0) aside of BAND


def test_without_grasp_bands_no_pull_is_set_aside_for_its_rope():
    win = _window()
    maps = _maps(win, [[2.0, 0.0]])
    masks = np.zeros((1, W, W), dtype=bool)
    stranding = score_outcomes(maps, masks, [win], [EYE], TARGET, BOX_XY, ASIDE_PULL[None], [BAND])
    assert not stranding.keeps_grasp[0]
    unguarded = score_outcomes(maps, masks, [win], [EYE], TARGET, BOX_XY, pulls_world=ASIDE_PULL[None])
    assert unguarded.keeps_grasp[0]


def test_a_landing_exactly_at_the_success_distance_still_needs_a_next_grasp():
    win = _window()
    args = (_maps(win, [[2.0, 0.0]]), np.zeros((1, W, W), dtype=bool), [win], [EYE], TARGET, BOX_XY,
            ASIDE_PULL[None], [BAND])
    reading = score_outcomes(*args)
    d = float(np.linalg.norm(reading.world - TARGET, axis=1)[0])  # about 1 m
    assert not score_outcomes(*args, success_distance=d).keeps_grasp[0]
    assert score_outcomes(*args, success_distance=float(np.nextafter(d, np.inf))).keeps_grasp[0]


def test_a_tether_guards_against_the_pulls_of_every_other_agent():
    # agent 1's rope: its band 2.4-2.6 m along y beside the box, its free end at (3, 2.5), 2.6 m long
    side_band = BAND[:, ::-1] * np.array([1.0, -1.0]) + np.array([3.0, 3.0])
    rope = Tether(agent=1, end_world=np.array([3.0, 2.5]), length_m=2.6, band_world=side_band)
    dragging = np.array([2.5, -0.8])  # 3.34 m from that end: the end is dragged out of the band
    assert rope.holds(BOX_XY) and not rope.holds(dragging)
    win = _window()
    args = (_maps(win, [dragging, dragging]), np.zeros((2, W, W), dtype=bool), [win] * 2, [EYE] * 2, TARGET,
            BOX_XY, np.array([[2.0, 0.0]] * 2), [None, None])
    for agents, kept in (([0, 2], [False, False]), ([2, 0], [False, False]), ([1, 2], [True, False])):
        result = score_outcomes(*args, agents=np.array(agents), tethers=[rope])
        assert list(result.keeps_grasp) == kept, agents


# -- step 7: settling within the success distance -------------------------------------------------------


def test_at_exactly_the_success_distance_the_least_harmful_pull_still_goes_ahead():
    win = _window()
    away = np.array([3.0, 0.9])  # further from the target than the box
    args = (_maps(win, [away]), np.zeros((1, W, W), dtype=bool), [win], [EYE], TARGET, BOX_XY)
    now = float(np.linalg.norm(BOX_XY - TARGET))
    assert not score_outcomes(*args, success_distance=now).declined  # not within it: stopping fails
    assert score_outcomes(*args, success_distance=float(np.nextafter(now, np.inf))).declined


def test_within_the_success_distance_a_pull_predicted_nearer_by_exactly_a_pixel_is_made():
    win = _window()
    maps, masks = _maps(win, [[2.5, 0.0]]), np.zeros((1, W, W), dtype=bool)  # out of region: no progress
    reading = score_outcomes(maps, masks, [win], [EYE], ORIGIN, BOX_XY)
    d = float(reading.scores[0])
    x = _solve(lambda x: float(np.linalg.norm(np.array([x, 0.0]) - ORIGIN)) - win.resolution, d, d + win.resolution,
               rising=True)

    def declined(box_x):
        return score_outcomes(maps, masks, [win], [EYE], ORIGIN, np.array([box_x, 0.0]), success_distance=10.0).declined

    assert not declined(x)
    assert declined(float(np.nextafter(x, -np.inf)))


# -- step 8: a pull that sets up another agent's -------------------------------------------------------

# the box between two opposite agents (at the origin and 6 m ahead), the target 0.4 m aside
OPPOSITE = PullReach(np.array([[0.0, 0.0], [6.0, 0.0]]), reach_m=0.77)
MIDDLE, ASIDE = np.array([3.0, 0.0]), np.array([3.0, 0.4])
TOWARDS_FIRST_ASIDE = np.array([2.6, 0.1])  # a pull by the first agent from which the second's gets nearer


def test_at_exactly_the_success_distance_a_pull_may_still_set_up_the_next():
    win = _window(MIDDLE)
    args = (_maps(win, [MIDDLE, TOWARDS_FIRST_ASIDE]), np.zeros((2, W, W), dtype=bool), [win] * 2, [EYE] * 2,
            ASIDE, MIDDLE)
    now = float(np.linalg.norm(MIDDLE - ASIDE))
    at = score_outcomes(*args, lookahead=OPPOSITE, success_distance=now)
    assert at.set_up and not at.on_region and int(np.argmin(at.scores)) == 1
    within = score_outcomes(*args, lookahead=OPPOSITE, success_distance=float(np.nextafter(now, np.inf)))
    assert not within.set_up and within.declined


def test_a_set_up_must_beat_the_box_staying_by_more_than_a_pixel():
    # no agent left to pull next: the look-ahead is the plain distance, and the threshold stands alone
    nobody = PullReach(np.zeros((0, 2)), reach_m=0.77)
    win = _window()
    maps, masks = _maps(win, [[2.5, 0.0]]), np.zeros((1, W, W), dtype=bool)  # out of region: no progress
    d = float(score_outcomes(maps, masks, [win], [EYE], ORIGIN, BOX_XY).scores[0])
    x = _solve(lambda x: nobody.nearest(np.array([x, 0.0]), ORIGIN) - win.resolution, d, d + win.resolution,
               rising=True)

    def set_up(box_x):
        return score_outcomes(maps, masks, [win], [EYE], ORIGIN, np.array([box_x, 0.0]), lookahead=nobody).set_up

    assert not set_up(x)
    assert set_up(float(np.nextafter(x, np.inf)))


def test_a_set_up_counts_the_next_pull_of_every_agent_but_the_one_pulling():
    # the target on the second agent's side; that agent's base 6 m ahead, facing back (x along world -x)
    target = np.array([3.5, 0.5])
    T_second = np.array([[-1.0, 0.0, 0.0, 6.0], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]])
    by_first = np.array([2.9, 0.5])  # from there the second agent's pull gets within 0.1 m
    by_second = np.array([3.2, 0.35])  # from there only the second agent's own pull would get nearer
    win = _window(MIDDLE)  # the box is 3 m ahead of either base, so one window serves both frames
    by_second_base = (np.linalg.inv(T_second) @ [*by_second, 0.0, 1.0])[:2]
    maps = np.stack([win.blob(by_first[None]), win.blob(by_second_base[None])])
    result = score_outcomes(maps, np.zeros((2, W, W), dtype=bool), [win] * 2, [EYE, T_second], target, MIDDLE,
                            lookahead=OPPOSITE)
    assert result.set_up and int(np.argmin(result.scores)) == 0
    np.testing.assert_allclose(result.world, [by_first, by_second], atol=0.01)
    first, second = OPPOSITE.bases_world
    assert result.scores[0] == pytest.approx(OPPOSITE.nearest(result.world[0], target, acting_base=first))
    assert result.scores[1] == pytest.approx(OPPOSITE.nearest(result.world[1], target, acting_base=second))
    # the second agent's own pull is left out: counted, it would score the second candidate far nearer
    assert result.scores[1] > OPPOSITE.nearest(result.world[1], target) + 0.1


# -- step 9: dead ends ------------------------------------------------------------------------------------

# the agent at the origin, the box 3 m ahead, the target 1.5 m ahead: a pull that overshoots the target
# leaves the box where the agent can only pull it further away
NEAR = np.array([1.5, 0.0])
OVERSHOT, SHORT = np.array([1.1, 0.0]), np.array([2.0, 0.0])  # 0.4 m and 0.5 m from the target
ALONE = PullReach(np.array([[0.0, 0.0]]), 0.77)


def _dead_end_scene():
    win = _window()
    goal = plan_lgp(win, NEAR)
    return (_maps(win, [OVERSHOT, SHORT]), np.stack([goal.mask] * 2), [win] * 2, [EYE] * 2, NEAR, BOX_XY), win


def test_a_landing_inside_the_success_distance_by_less_than_dpns_error_is_still_a_dead_end():
    args, _ = _dead_end_scene()
    reading = score_outcomes(*args, success_distance=0.2)
    assert reading.on_region
    d = float(np.linalg.norm(reading.world - NEAR, axis=1)[0])  # the overshot landing's, about 0.4 m
    assert int(np.argmin(score_outcomes(*args, lookahead=ALONE, success_distance=d + 0.02).scores)) == 1
    # exactly the margin inside: still a dead end; a bit further inside: the episode may end there
    sd = _solve(lambda s: s - DEAD_END_MARGIN_M, d, d + DEAD_END_MARGIN_M, rising=True)
    at = score_outcomes(*args, lookahead=ALONE, success_distance=sd)
    assert int(np.argmin(at.scores)) == 1 and np.isinf(at.scores[0])
    inside = score_outcomes(*args, lookahead=ALONE, success_distance=float(np.nextafter(sd, np.inf)))
    assert int(np.argmin(inside.scores)) == 0


def test_a_landing_from_which_one_more_pull_gains_a_pixel_is_no_dead_end():
    # the same kind of scene nearer the agent (box 2.2 m ahead, target 0.8 m), where the look-ahead's
    # distances are as fine as the readings' (coordinates and distances both between 1 and 2 m)
    box, target = np.array([2.2, 0.0]), np.array([0.8, 0.0])
    win = _window(box)
    goal = plan_lgp(win, target)
    overshot, short = [0.35, 0.0], [1.9, 0.0]  # 0.45 m and 1.1 m from the target
    args = (_maps(win, [overshot, short]), np.stack([goal.mask] * 2), [win] * 2, [EYE] * 2, target, box)
    reading = score_outcomes(*args, success_distance=0.2)
    assert reading.on_region
    d = float(np.linalg.norm(reading.world - target, axis=1)[1])  # the short landing's

    def onward(move_m):
        return float(PullReach(ALONE.bases_world, ALONE.reach_m, move_m).nearest_all(reading.world, target)[1])

    def choice(move_m):
        scores = score_outcomes(*args, lookahead=PullReach(ALONE.bases_world, ALONE.reach_m, move_m),
                                success_distance=0.2).scores
        return int(np.argmin(scores)), bool(np.isinf(scores[0]))

    # from the overshot landing every pull goes away: a dead end, whatever the pulls' length
    assert ALONE.nearest_all(reading.world, target)[0] == pytest.approx(np.linalg.norm(reading.world[0] - target))
    assert onward(0.3) == pytest.approx(d - 0.3, abs=0.01)  # from the short one the next pull gains 0.3 m
    assert choice(0.3) == (1, True)
    # pulls just long enough to gain exactly a pixel: still no dead end; a nanometre shorter: both are
    # dead ends, and both stay in the running
    move = _solve(onward, d - win.resolution, win.resolution, rising=False)
    assert choice(move) == (1, True)
    assert choice(move - 1e-9) == (0, False)
