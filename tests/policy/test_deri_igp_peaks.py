"""Reading DPN's outcome maps: each map's peak, refined to the value-weighted centroid of the 3 x 3 cells
around it (app/policy/deri_igp/scoring.py), on maps whose centroids are worked out by hand."""

import numpy as np

from app.policy.deri_igp.scoring import peak_positions

W = 64


def test_each_maps_peak_is_refined_to_the_centroid_of_its_3_by_3_cells():
    maps = np.zeros((3, W, W))
    # Map 0: peak 1.0 at (10, 20), 0.5 right of it, 0.25 below it and 0.25 up-left: weights sum to 2;
    # rows (10 + 5 + 2.75 + 2.25) / 2 = 10, columns (20 + 10.5 + 5 + 4.75) / 2 = 20.125.
    maps[0, 10, 20], maps[0, 10, 21], maps[0, 11, 20], maps[0, 9, 19] = 1.0, 0.5, 0.25, 0.25
    maps[0, 40, 40] = 0.9  # lower and far away: no part of the peak
    # Map 1: peak 0.8 at (30, 7) and 0.8 / 4 in the cell above-right: (29.8, 7.2).
    maps[1, 30, 7], maps[1, 29, 8] = 0.8, 0.2
    maps[1, 33, 7] = 0.7  # two rows beyond the 3 x 3 cells
    # Map 2: nothing: the first cell, value 0.
    rc, peak = peak_positions(maps)
    np.testing.assert_allclose(rc, [[10.0, 20.125], [29.8, 7.2], [0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(peak, [1.0, 0.8, 0.0])


def test_a_lone_peak_is_its_own_cell():
    maps = np.zeros((1, W, W))
    maps[0, 50, 3] = 0.6
    rc, peak = peak_positions(maps)
    np.testing.assert_allclose(rc, [[50.0, 3.0]], atol=1e-12)
    assert peak[0] == 0.6
