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


def test_at_the_maps_edge_the_cells_beyond_repeat_the_edge_cells():
    # The 3 x 3 cells' rows and columns are clipped into the map, so a peak on an edge counts that
    # edge's cells twice (once for themselves, once for the row or column beyond).
    maps = np.zeros((2, W, W))
    # Map 0: the corner (0, 0): 1.0, 0.5 below, 0.25 right. Rows [0, 0, 1], columns [0, 0, 1]: the
    # patch is [[1, 1, .25], [1, 1, .25], [.5, .5, 0]], weights 5.5; rows 1 / 5.5, columns 0.5 / 5.5.
    maps[0, 0, 0], maps[0, 1, 0], maps[0, 0, 1] = 1.0, 0.5, 0.25
    # Map 1: the far corner (63, 63): 1.0, 0.5 above, 0.25 left. Rows and columns [62, 63, 63]: the
    # patch is [[0, .5, .5], [.25, 1, 1], [.25, 1, 1]], weights 5.5 again; rows (62 + 63 * 4.5) / 5.5,
    # columns (62 * 0.5 + 63 * 5) / 5.5.
    maps[1, W - 1, W - 1], maps[1, W - 2, W - 1], maps[1, W - 1, W - 2] = 1.0, 0.5, 0.25
    rc, peak = peak_positions(maps)
    np.testing.assert_allclose(rc, [[1 / 5.5, 0.5 / 5.5], [345.5 / 5.5, 346 / 5.5]], atol=1e-12)
    np.testing.assert_allclose(peak, [1.0, 1.0])


def test_cells_two_away_from_the_peak_are_no_part_of_it():
    maps = np.zeros((1, W, W))
    maps[0, 20, 20], maps[0, 21, 21] = 1.0, 0.5  # the peak and one neighbour: (20 + 10.5) / 1.5 each way
    maps[0, 18, 20], maps[0, 22, 20] = 0.6, 0.4  # two rows above and below: outside the 3 x 3 cells
    maps[0, 20, 18], maps[0, 20, 22] = 0.3, 0.7  # two columns left and right
    rc, _ = peak_positions(maps)
    np.testing.assert_allclose(rc, [[30.5 / 1.5, 30.5 / 1.5]], atol=1e-12)


def test_an_empty_map_reads_its_first_cell_without_dividing_by_zero():
    # DPN's maps are sigmoids, never negative: an empty patch is an all-zero map, read at its first cell
    with np.errstate(all="raise"):
        rc, peak = peak_positions(np.zeros((2, W, W)))
    np.testing.assert_array_equal(rc, [[0.0, 0.0], [0.0, 0.0]])
    np.testing.assert_array_equal(peak, [0.0, 0.0])
