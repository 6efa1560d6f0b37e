"""The tether guard (step 6) and the dead-end rule (step 9) change the choice where they act, on DPN-shaped
outcome maps built for a scene where each one matters. No seed of the fake world tried so far puts
either in the way of the policy's first decision, so these scenes are drawn by hand, in one agent's
base frame (= the world frame): the box ahead of the base, two candidate pulls by agent 0 whose
predicted landings are blobs on the S-RPM windows the policy reads."""

import numpy as np

from app.perception.maps import MapConfig, SRPMWindow
from app.policy.deri_igp.rope_geometry import PullReach, Tether
from app.policy.deri_igp.scoring import score_outcomes

SUCCESS_DISTANCE = 0.1


def _blob_maps(window: SRPMWindow, landings: list[tuple[float, float]]) -> np.ndarray:
    """One outcome map per candidate: a Gaussian of DPN's width centred on its predicted box landing."""
    rows, cols = np.mgrid[0:window.size, 0:window.size]
    maps = []
    for xy in landings:
        r, c = window.to_pixel(np.array(xy))[0]
        maps.append(np.exp(-((rows - r) ** 2 + (cols - c) ** 2) / (2 * 2.0 ** 2)))
    return np.array(maps)


def _choice(box, target, landings, **guards) -> int:
    window = SRPMWindow(np.array(box), MapConfig())
    maps = _blob_maps(window, landings)
    n = len(landings)
    scores = score_outcomes(maps, np.ones_like(maps, dtype=bool), [window] * n, [np.eye(4)] * n,
                            np.array(target), np.array(box), success_distance=SUCCESS_DISTANCE, **guards)
    assert np.isfinite(scores.scores).any()
    return int(np.argmin(scores.scores))


def test_the_tether_guard_sets_aside_a_pull_that_drags_another_agents_rope_out_of_its_grasp():
    box, target = (1.5, 0.0), (1.0, 0.4)
    near, short = (1.1, 0.35), (1.35, 0.1)  # agent 0's two pulls: the nearer one drags agent 1's rope
    end = np.array([2.5, 1.0])  # agent 1's rope end, its grasp band around it
    tether = Tether(1, end, 1.48, end[None] + np.array([[0.0, 0.0], [0.02, 0.0], [0.0, 0.02]]))
    # the rope reaches its end with the box where it is and after the short pull, not after the near one
    assert tether.holds(np.array(box)) and tether.holds(np.array(short)) and not tether.holds(np.array(near))
    common = dict(pulls_world=np.array([near, short]), bands_world=[None, None], agents=np.array([0, 0]))
    assert _choice(box, target, [near, short], **common) == 0
    assert _choice(box, target, [near, short], tethers=[tether], **common) == 1
    # a tether is agent 1's: its own pulls are not set aside by it
    assert _choice(box, target, [near, short], tethers=[tether], **{**common, "agents": np.array([1, 1])}) == 0


def test_the_dead_end_rule_prefers_a_landing_from_which_another_pull_gets_nearer():
    box, target = (2.0, 0.0), (1.2, 0.5)
    dead, onward = (1.0, 0.3), (1.7, 0.3)  # the first is nearer, but the target lies behind it from the base
    reach = PullReach(np.array([[0.0, 0.0]]), 0.85)
    assert reach.nearest(np.array(dead), np.array(target)) >= np.linalg.norm(np.subtract(dead, target)) - 1e-9
    assert reach.nearest(np.array(onward), np.array(target)) < 0.1
    assert _choice(box, target, [dead, onward], lookahead=reach, dead_end=False) == 0
    assert _choice(box, target, [dead, onward], lookahead=reach, dead_end=True) == 1
    assert _choice(box, target, [dead, onward]) == 0  # without the look-ahead step 9 cannot run
