"""The box state from one frame (app/perception/state.py) on frames built by hand: a camera 1.5 m above
the floor looking straight down, a box whose top is 0.10 m up, its 4 mm indicator disc, and a rope on the
floor. Every expected position is worked out here from that geometry (1 px is 1.5 cm on the floor).
"""

import numpy as np
import pytest

from app.core.frames import Frame, Intrinsics
from app.perception.segmentation import INDICATOR, OBJECT, ROPE, ColourThresholds
from app.perception.state import box_position, own_rope_seen, perceive
from calibration.agent_calibration import AgentCalibration

K = Intrinsics(width=160, height=120, fx=100.0, fy=100.0, cx=80.0, cy=60.0)
CAMERA = np.array([1.0, 0.0, 1.5])  # in the base frame
T_BASE_CAM = np.eye(4)
T_BASE_CAM[:3, :3] = np.diag([1.0, -1.0, -1.0])  # optical axis down, image x along base x
T_BASE_CAM[:3, 3] = CAMERA
CALIBRATION = AgentCalibration(T_BASE_CAM, np.eye(4))
TOP, DISC = 0.10, 0.104  # heights of the box top and of the indicator's top
BOX_ROWS, BOX_COLS = slice(50, 70), slice(90, 110)
DISC_ROWS, DISC_COLS = slice(58, 62), slice(98, 102)


def ray_at_height(u, v, height, camera_z=CAMERA[2]):
    """Where the ray through pixel (u, v) is `height` above the floor, in the base frame."""
    depth = camera_z - height
    return np.array([CAMERA[0] + (u - K.cx) / K.fx * depth, -(v - K.cy) / K.fy * depth, height])


def camera_at(camera_z, floor_z=0.0):
    """The downward camera `camera_z` above the floor, which lies at base z = floor_z."""
    T = T_BASE_CAM.copy()
    T[2, 3] = floor_z + camera_z
    return AgentCalibration(T, np.eye(4), np.array([0.0, 0.0, 1.0, -floor_z]))


def scene(disc=True, disc_bias=0.0, box_depth=True, camera_z=CAMERA[2]):
    """(frame, labels): floor everywhere, the box's top face, the disc on it (its depth `disc_bias`
    too deep, as stereo noise makes a small target), and a 3 px wide rope on the floor along row 60."""
    depth = np.full((K.height, K.width), camera_z, dtype=np.float32)
    rgb = np.full((K.height, K.width, 3), 110, dtype=np.uint8)
    labels = np.zeros((K.height, K.width), dtype=np.uint8)
    depth[BOX_ROWS, BOX_COLS] = camera_z - TOP if box_depth else 0.0
    rgb[BOX_ROWS, BOX_COLS] = (20, 200, 40)
    labels[BOX_ROWS, BOX_COLS] = OBJECT
    if disc:
        depth[DISC_ROWS, DISC_COLS] = camera_z - DISC + disc_bias
        rgb[DISC_ROWS, DISC_COLS] = (200, 20, 200)
        labels[DISC_ROWS, DISC_COLS] = INDICATOR
    rgb[59:62, 20:88] = (240, 90, 10)
    labels[59:62, 20:88] = ROPE
    return Frame(rgb, depth, K, 0.0), labels


def test_the_box_is_where_the_ray_through_the_discs_centroid_meets_its_top():
    frame, labels = scene()
    position, used = box_position(frame, labels, CALIBRATION)
    assert used == 16
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC), atol=1e-6)


def test_the_box_top_around_the_disc_corrects_the_discs_own_noisy_depth():
    # The disc's 16 pixels read 1 cm too deep; the 128 box-top pixels within 4 px of it, plus the disc's
    # thickness, outvote them: the height is the disc's true one.
    frame, labels = scene(disc_bias=0.01)
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC), atol=1e-6)


def test_box_top_pixels_further_than_4_px_from_the_disc_or_off_its_height_are_left_out():
    # Box pixels 5 px or more from the disc read 1.5 cm high, more than the disc's 16 pixels: counted,
    # they would raise the height; they are too far out (and beyond the 2 cm window of the top face).
    frame, labels = scene(disc_bias=0.0)
    ring = np.zeros(labels.shape, dtype=bool)
    ring[BOX_ROWS, BOX_COLS] = True
    ring[53:67, 93:107] = False  # the disc's 4 x 4 and 5 px around it
    frame.depth_m[ring] = CAMERA[2] - TOP - 0.015
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC), atol=1e-6)
    # And box sides far below the top (here a whole face 5 cm lower) do not count either.
    frame, labels = scene(disc_bias=0.01)
    around = np.zeros(labels.shape, dtype=bool)
    around[54:66, 94:106] = True
    frame.depth_m[around & (labels == OBJECT)] += 0.05
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC - 0.01), atol=1e-6)


def test_without_the_disc_the_box_is_the_centre_of_its_highest_points():
    frame, labels = scene(disc=False)
    frame.depth_m[BOX_ROWS, 90:94] = CAMERA[2] - 0.05  # a side face, lower: not the top
    position, used = box_position(frame, labels, CALIBRATION)
    assert used == 400
    expected = ray_at_height(101.5, 59.5, TOP)  # the centre of columns 94-109 of the top face
    np.testing.assert_allclose(position, expected, atol=1e-6)


def test_a_disc_without_depth_or_of_one_pixel_gives_the_box_top_instead():
    frame, labels = scene(disc_bias=0.0)
    frame.depth_m[DISC_ROWS, DISC_COLS] = 0.0  # a hole where the disc is
    position, used = box_position(frame, labels, CALIBRATION)
    assert used == 400 - 16
    assert position[2] == pytest.approx(TOP)
    frame, labels = scene()
    labels[DISC_ROWS, DISC_COLS] = OBJECT
    labels[60, 100] = INDICATOR
    position, used = box_position(frame, labels, CALIBRATION)
    assert used == 399 and position[2] == pytest.approx(TOP, abs=0.01)  # the box without that pixel


def test_two_disc_pixels_are_enough():
    frame, labels = scene()
    labels[DISC_ROWS, DISC_COLS] = OBJECT
    labels[60, 100:102] = INDICATOR
    position, used = box_position(frame, labels, CALIBRATION)
    assert used == 2
    np.testing.assert_allclose(position[:2], ray_at_height(100.5, 60.0, DISC)[:2], atol=0.01)


@pytest.mark.parametrize(("pixels", "seen"), [(5, False), (6, True)])
def test_a_box_of_fewer_than_6_pixels_is_not_seen(pixels, seen):
    frame, labels = scene(disc=False)
    labels[labels == OBJECT] = 0
    labels[60, 100:100 + pixels] = OBJECT
    position, used = box_position(frame, labels, CALIBRATION)
    assert (position is not None) == seen and used == (pixels if seen else 0)


def test_a_box_without_depth_is_not_seen():
    frame, labels = scene(disc=False, box_depth=False)
    assert box_position(frame, labels, CALIBRATION) == (None, 0)


def test_a_disc_whose_ray_never_comes_down_to_its_height_is_not_used():
    # A camera looking up: the ray through the disc's pixels rises; the box top is still used.
    frame, labels = scene()
    T = T_BASE_CAM.copy()
    T[:3, :3] = np.diag([1.0, 1.0, 1.0])  # optical axis up
    T[:3, 3] = [1.0, 0.0, -1.5]
    _, used = box_position(frame, labels, AgentCalibration(T, np.eye(4)))
    assert used == 400 - 16


def test_perceive_finds_the_box_and_the_rope_on_the_floor():
    frame, _ = scene()
    view = perceive(frame, CALIBRATION, ColourThresholds())
    np.testing.assert_allclose(view.box_base, ray_at_height(99.5, 59.5, DISC), atol=1e-6)
    assert view.box_pixels == 16 and view.rope_visible
    # Every second rope pixel in each direction: rows 60, columns 20, 22, ..., 86, on the floor.
    expected = np.array([ray_at_height(u, 60, 0.0) for u in range(20, 88, 2)])
    np.testing.assert_allclose(view.rope_points_base, expected, atol=1e-6)
    assert view.labels.shape == (K.height, K.width) and (view.labels == ROPE).sum() == 3 * 68


def test_perceive_without_enough_rope_says_so():
    frame, _ = scene()
    frame.rgb[59:62, 20:88] = 110
    frame.rgb[59:62, 40:43] = (240, 90, 10)  # 9 rope pixels, of which every second row and column: 4
    view = perceive(frame, CALIBRATION, ColourThresholds())
    assert not view.rope_visible


def rope_line(n, radius=0.5):
    return np.column_stack([np.full(n, radius), np.linspace(-0.1, 0.1, n), np.zeros(n)])


@pytest.mark.parametrize(("n", "seen"), [(7, False), (8, True)])
def test_own_rope_needs_30_pixels_at_the_sampling_stride(n, seen):
    # Every second pixel in each direction is sampled: 8 points stand for 32 pixels, 7 for 28.
    assert own_rope_seen(rope_line(n), np.array([1.2, 0.0, 0.1])) == seen
    assert own_rope_seen(rope_line(n), None) == seen


def test_own_rope_is_the_rope_nearer_the_base_than_the_box_less_the_margin():
    box = np.array([1.2, 0.0, 0.1])
    assert own_rope_seen(rope_line(10, radius=1.0), box)  # 1.0 m out: within 1.2 - 0.15
    assert not own_rope_seen(rope_line(10, radius=1.1), box)  # another agent's rope, near the box
    assert own_rope_seen(rope_line(10, radius=1.1), box, margin=0.05)
    assert own_rope_seen(rope_line(10, radius=1.1), None)  # the box unseen: any rope counts
    far = rope_line(10, radius=0.95)
    far[:, 2] = -2.0  # only the horizontal distance counts, not the height
    assert own_rope_seen(far, box)


def disc_with_top_at_4_px(side, rows=(58, 60), cols=(98, 100)):
    """A 2 x 2 disc reading 1 cm deep, and box top only in one line of pixels exactly 4 px to one side of
    it (10 pixels), the rest of the box too high to count: that line alone corrects the disc's height."""
    frame, labels = scene(disc=False)
    labels[labels == OBJECT] = 0
    frame.depth_m[:] = CAMERA[2]
    r0, c0 = rows[0], cols[0]
    line = {"right": (slice(r0 - 4, r0 + 6), c0 + 5), "left": (slice(r0 - 4, r0 + 6), c0 - 4),
            "below": (r0 + 5, slice(c0 - 4, c0 + 6)), "above": (r0 - 4, slice(c0 - 4, c0 + 6))}[side]
    labels[line] = OBJECT
    frame.depth_m[line] = CAMERA[2] - TOP
    labels[r0:r0 + 2, c0:c0 + 2] = INDICATOR
    frame.depth_m[r0:r0 + 2, c0:c0 + 2] = CAMERA[2] - DISC + 0.01
    return frame, labels, ray_at_height(c0 + 0.5, r0 + 0.5, DISC)


@pytest.mark.parametrize("side", ["right", "left", "below", "above"])
def test_box_top_exactly_4_px_from_the_disc_counts_on_every_side(side):
    frame, labels, expected = disc_with_top_at_4_px(side)
    position, used = box_position(frame, labels, CALIBRATION)
    assert used == 4
    np.testing.assert_allclose(position, expected, atol=1e-6)


@pytest.mark.parametrize("side", ["above", "left", "below", "right"])
def test_box_top_around_a_disc_at_the_image_edge_counts(side):
    # The disc's first row (column) is row 4 (column 4): the box top 4 px above (left of) it is the
    # image's edge, and the window around the disc starts there.
    frame, labels, expected = disc_with_top_at_4_px(side, rows=(4, 6), cols=(4, 6))
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, expected, atol=1e-6)


def test_box_top_further_than_4_px_sideways_is_left_out():
    # 96 box-top pixels 5 to 8 px either side of a disc 1 cm deep read 6 mm high (within the top face's
    # window, so only their distance leaves them out), against 44 true ones at 4 px and the disc's 16.
    frame, labels = scene(disc_bias=0.01)
    inner = np.zeros(labels.shape, dtype=bool)
    inner[55:65, 95:105] = True  # within 3 px of the disc
    labels[inner & (labels == OBJECT)] = 0
    frame.depth_m[inner & (labels == 0)] = CAMERA[2]
    far = np.zeros(labels.shape, dtype=bool)
    far[54:66, 90:110] = True
    far[:, 94:106] = False
    frame.depth_m[far] = CAMERA[2] - TOP - 0.006
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC), atol=1e-6)


def level_camera(tilt_up=0.0):
    """A camera 0.5 m up looking along base +x, tilted up by `tilt_up`, and intrinsics whose centre row
    is the disc's centroid row, so the disc's ray is level when the camera is."""
    c, s = np.cos(tilt_up), np.sin(tilt_up)
    forward, down = np.array([c, 0.0, s]), np.array([s, 0.0, -c])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([np.cross(down, forward), down, forward])  # x right, y down, z forward
    T[:3, 3] = [0.0, 0.0, 0.5]
    return AgentCalibration(T, np.eye(4)), Intrinsics(K.width, K.height, K.fx, K.fy, K.cx, 59.5)


@pytest.mark.parametrize("tilt_up", [0.0, 0.5], ids=["level", "tilted-up"])
def test_a_disc_whose_ray_is_level_or_rises_is_not_used(tilt_up):
    frame, labels = scene()
    calibration, intrinsics = level_camera(tilt_up)
    frame = Frame(frame.rgb, frame.depth_m, intrinsics, 0.0)
    position, used = box_position(frame, labels, calibration)
    assert used == 400 - 16 and np.all(np.isfinite(position))


@pytest.mark.parametrize(("camera_z", "floor_z"), [(0.8, 0.0), (1.5, -0.2)], ids=["low-camera", "raised-base"])
def test_the_box_from_a_low_camera_or_a_base_above_the_floor(camera_z, floor_z):
    # Depths under 1 m; and a base on a 0.2 m plinth, the floor at base z = -0.2: heights are above the floor.
    frame, labels = scene(disc_bias=0.01, camera_z=camera_z)
    position, used = box_position(frame, labels, camera_at(camera_z, floor_z))
    assert used == 16
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC, camera_z) + [0, 0, floor_z], atol=1e-6)
    frame, labels = scene(disc=False, camera_z=camera_z)
    position, used = box_position(frame, labels, camera_at(camera_z, floor_z))
    assert used == 400 and position[2] == pytest.approx(TOP + floor_z, abs=1e-6)


def test_a_disc_reading_high_is_corrected_by_the_box_top_too():
    frame, labels = scene(disc_bias=-0.01)
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, ray_at_height(99.5, 59.5, DISC), atol=1e-6)


def test_pixels_next_to_the_disc_that_are_not_box_do_not_count():
    # A glove over the box (unlabelled) 6 mm above its top, left of the disc, 20 pixels: more than the
    # disc's 4 and the box top's 10 together, and within the top face's height window.
    frame, labels, expected = disc_with_top_at_4_px("right")
    frame.depth_m[56:66, 94:96] = CAMERA[2] - TOP - 0.006
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, expected, atol=1e-6)


def test_without_the_disc_the_top_face_is_the_highest_30_percent():
    # A top face tilted by stereo error: each row 1 mm higher than the one below it. The highest 30 %
    # are its top 6 rows (50-55), whose centre is row 52.5.
    frame, labels = scene(disc=False)
    for k, row in enumerate(range(BOX_ROWS.stop - 1, BOX_ROWS.start - 1, -1)):
        frame.depth_m[row, BOX_COLS] = CAMERA[2] - TOP - 0.001 * k
    position, _ = box_position(frame, labels, CALIBRATION)
    expected = ray_at_height(99.5, 52.5, TOP + 0.0165)
    np.testing.assert_allclose(position[:2], expected[:2], atol=2e-3)
    assert position[2] == pytest.approx(TOP + 0.0165, abs=1e-6)


@pytest.mark.parametrize(("columns", "visible"), [(16, True), (14, False)])
def test_perceive_needs_8_sampled_rope_pixels(columns, visible):
    # A rope two rows thick: every second row and column samples `columns` / 2 of its pixels, each
    # standing for 4: 8 samples are 32 pixels (seen), 7 are 28 (not).
    frame, _ = scene()
    frame.rgb[59:62, 20:88] = 110
    frame.rgb[60:62, 40:40 + columns] = (240, 90, 10)
    view = perceive(frame, CALIBRATION, ColourThresholds())
    assert len(view.rope_points_base) == columns // 2
    assert view.rope_visible == visible


def test_own_rope_is_measured_from_the_boxs_horizontal_distance():
    rope = np.column_stack([np.full(10, 0.1), np.linspace(0.9, 1.0, 10), np.zeros(10)])  # along y, 0.9-1 m out
    assert not own_rope_seen(rope, np.array([0.0, 1.1, 0.1]))  # within 0.15 m of a box 1.1 m out along y
    assert own_rope_seen(rope, np.array([0.0, 1.2, 0.1]))
    assert not own_rope_seen(rope, np.array([0.0, 1.1, 0.9]))  # a box seen high up is no further away


def test_agent_view_says_whether_its_own_rope_is_seen_and_is_immutable():
    import dataclasses

    from app.perception.state import AgentView

    near, box = rope_line(10, radius=1.0), np.array([1.2, 0.0, 0.1])
    assert AgentView(box, 50, near, True).own_rope_visible is True
    assert AgentView(box, 50, rope_line(10, radius=1.1), True).own_rope_visible is False
    with pytest.raises(dataclasses.FrozenInstanceError):
        AgentView(box, 50, near, True).box_pixels = 0


@pytest.mark.parametrize("edge", ["top", "left"])
def test_box_top_around_a_disc_two_pixels_from_the_image_edge_counts(edge):
    # The window around the disc is cut off by the image's edge: its first rows (columns) are rows
    # (columns) 0 and 1, where the only box top is.
    frame, labels, expected = disc_with_top_at_4_px("right", rows=(2, 4), cols=(2, 4))
    labels[labels == OBJECT] = 0
    frame.depth_m[labels == 0] = CAMERA[2]
    strip = (slice(0, 2), slice(0, 8)) if edge == "top" else (slice(0, 8), slice(0, 2))
    labels[strip] = OBJECT
    frame.depth_m[strip] = CAMERA[2] - TOP
    position, _ = box_position(frame, labels, CALIBRATION)
    np.testing.assert_allclose(position, expected, atol=1e-6)
