"""Each reality-gap shift (sim_fakes/shifts.py) changes the world or the sensor as it is defined, seen
in the world's own state: the contacts' friction, the box's mass, the rope's hinges, the calibration
given to perception against the camera's true pose, the rendered depth's noise and colours, where the
arm's pulls end and how often the gripper misses."""

import colorsys

import mujoco
import numpy as np
import pytest

from app.core.errors import UserError
from app.core.ur5e import tool_down_pose
from app.rig.devices import open_episode
from app.rig.rig import RigRequest
from sim_fakes import shifts
from sim_fakes.appearance import HUE_TOLERANCE_DEG, SATURATION_SCALE, VALUE_SCALE
from sim_fakes.camera import BASELINE_M, SUBPIXEL
from sim_fakes.grasp import rope_between_fingers
from sim_fakes.world import T_base_camera

SEED = 3


@pytest.fixture
def rigs(settings):
    """open(shift) -> a fake rig for episode SEED under that shift; all closed afterwards."""
    opened = []

    def open_(shift=()):
        rig = open_episode(RigRequest(fake=True, n_agents=2, shift=tuple(shift)), settings, SEED)
        opened.append(rig)
        return rig
    yield open_
    for rig in opened:
        rig.close()


def world_of(rig):
    return rig.agents[0].arm.world


def contact_friction(world, other: str) -> list[float]:
    """The sliding friction of every active contact between a rope and the geom `other`."""
    m, d = world.model, world.data
    geom = m.geom(other).id
    ropes = {g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("rope")}
    return [float(c.friction[0]) for c in d.contact[:d.ncon]
            if {c.geom1, c.geom2} & {geom} and {c.geom1, c.geom2} & ropes]


def box_floor_friction(world) -> list[float]:
    m, d = world.model, world.data
    pair = {m.geom("box").id, m.geom("floor").id}
    return [float(c.friction[0]) for c in d.contact[:d.ncon] if {c.geom1, c.geom2} == pair]


def test_the_flag_names_every_valid_shift_on_an_unknown_name_or_a_value_outside_its_range():
    with pytest.raises(UserError, match="unknown shift 'box-weight'.*valid shifts: rope-floor-friction"):
        shifts.parse("box-weight=2")
    with pytest.raises(UserError, match=r"box-mass=20 is outside x0.1 to x10.*grasp-miss \(0 to 1\)"):
        shifts.parse("box-mass=20")
    with pytest.raises(UserError, match="grasp-miss=nan is outside"):
        shifts.parse("grasp-miss=nan")
    with pytest.raises(UserError, match="expected NAME=VALUE"):
        shifts.parse("box-mass")
    with pytest.raises(UserError, match="given twice"):
        shifts.parse("box-mass=2,box-mass=3")
    # Any order in, the catalogue's order out; the label is what --shift takes back.
    parsed = shifts.parse("camera-tilt-deg=0.5, camera-offset-mm=5")
    assert parsed == (("camera-offset-mm", 5.0), ("camera-tilt-deg", 0.5))
    assert shifts.parse(shifts.label(parsed)) == parsed
    for cell in shifts.STANDARD_SET:  # the standard set is made of valid shifts
        assert shifts.parse(shifts.label(cell)) == cell
    assert len(shifts.STANDARD_SET) == 14 and shifts.label(()) == "nominal"


def test_rope_floor_friction_scales_the_friction_of_the_ropes_contacts_with_the_floor(rigs):
    nominal, shifted = (contact_friction(world_of(rigs(s)), "floor") for s in ((), (("rope-floor-friction", 2.0),)))
    assert nominal and shifted  # the ropes lie on the floor
    assert np.allclose(shifted, 2.0 * np.median(nominal)) and np.allclose(nominal, np.median(nominal))
    assert world_of(rigs()).physics.rope_floor_friction == pytest.approx(np.median(nominal))


def test_box_floor_friction_scales_the_friction_under_the_box(rigs):
    nominal = box_floor_friction(world_of(rigs()))
    shifted = box_floor_friction(world_of(rigs((("box-floor-friction", 0.5),))))
    assert nominal and shifted
    assert np.allclose(shifted, 0.5 * np.array(nominal)[0])
    # the ropes' friction is not the box's: it stays
    assert contact_friction(world_of(rigs((("box-floor-friction", 0.5),))), "floor") == \
        pytest.approx(contact_friction(world_of(rigs()), "floor"))


def test_box_mass_scales_the_box_bodys_mass(rigs):
    def mass(world):
        return float(world.model.body_mass[world.box_body])

    nominal, heavy = mass(world_of(rigs())), mass(world_of(rigs((("box-mass", 2.0),))))
    indicator = 0.001  # the indicator disc on its top weighs the same in both
    assert heavy - indicator == pytest.approx(2.0 * (nominal - indicator), rel=1e-6)


def test_rope_stiffness_scales_every_rope_hinges_spring(rigs):
    def hinge_stiffness(world):
        m = world.model
        return np.array([m.jnt_stiffness[j] for j in range(m.njnt) if m.body(m.jnt_bodyid[j]).name.startswith("rope")])

    nominal, soft = hinge_stiffness(world_of(rigs())), hinge_stiffness(world_of(rigs((("rope-stiffness", 0.3),))))
    assert len(nominal) > 20 and np.all(nominal > 0)
    assert soft == pytest.approx(0.3 * nominal)


def true_T_base_cam(world, agent: int) -> np.ndarray:
    """The camera's pose as the world renders it, in the agent's base frame, OpenCV axes."""
    mujoco.mj_forward(world.model, world.data)
    cam = world.model.camera(f"cam{agent}").id
    T_world_cam = np.eye(4)
    T_world_cam[:3, :3] = world.data.cam_xmat[cam].reshape(3, 3) @ np.diag([1.0, -1.0, -1.0])  # MuJoCo looks down -z
    T_world_cam[:3, 3] = world.data.cam_xpos[cam]
    return np.linalg.inv(world.T_world_base[agent]) @ T_world_cam


def test_camera_extrinsics_give_perception_a_pose_off_the_cameras_true_one_by_the_offset_and_tilt(rigs):
    nominal = rigs()
    for i, agent in enumerate(nominal.agents):
        assert agent.calibration.T_base_cam == pytest.approx(true_T_base_cam(world_of(nominal), i), abs=1e-6)
    shifted = rigs((("camera-offset-mm", 10.0), ("camera-tilt-deg", 1.0)))
    directions = []
    for i, agent in enumerate(shifted.agents):
        true, believed = true_T_base_cam(world_of(shifted), i), agent.calibration.T_base_cam
        assert true == pytest.approx(T_base_camera(), abs=1e-6)  # the camera itself did not move
        offset = believed[:3, 3] - true[:3, 3]
        assert np.linalg.norm(offset) == pytest.approx(0.010, abs=1e-6)
        turn = believed[:3, :3] @ true[:3, :3].T
        angle = np.degrees(np.arccos(np.clip((np.trace(turn) - 1) / 2, -1, 1)))
        assert angle == pytest.approx(1.0, abs=1e-3)
        directions.append(offset / np.linalg.norm(offset))
    assert abs(directions[0] @ directions[1]) < 0.999  # each agent's error is its own


def depth_error_per_z2(rig) -> float:
    """The rendered depth's error against the noiseless render, over z^2, on the floor 2-5 m away."""
    camera = rig.agents[0].camera
    noisy = camera.read().depth_m
    renderer = camera.renderer
    renderer.enable_depth_rendering()
    renderer.update_scene(world_of(rig).data, camera=camera.camera)
    clean = renderer.render().astype(np.float64)
    renderer.disable_depth_rendering()
    use = (noisy > 0) & (clean > 2.0) & (clean < 5.0)
    assert use.sum() > 10_000
    return float(np.std((noisy[use] - clean[use]) / clean[use] ** 2))


def test_depth_noise_scales_the_rendered_depths_stereo_error(rigs):
    model = SUBPIXEL / (rigs().agents[0].camera.intrinsics.fx * BASELINE_M)  # D455: sigma = z^2 s / (f b)
    assert depth_error_per_z2(rigs()) == pytest.approx(model, rel=0.1)
    assert depth_error_per_z2(rigs((("depth-noise", 2.0),))) == pytest.approx(2.0 * model, rel=0.1)


def rendered_hsv(rig, geom: str) -> np.ndarray:
    """Median (hue degrees, saturation, value) of the pixels where `geom` is seen, camera noise and all."""
    camera, world = rig.agents[0].camera, world_of(rig)
    rgb = camera.read().rgb
    renderer = camera.renderer
    renderer.enable_segmentation_rendering()
    renderer.update_scene(world.data, camera=camera.camera)
    ids = renderer.render()[..., 0]
    renderer.disable_segmentation_rendering()
    pixels = rgb[ids == world.model.geom(geom).id] / 255.0
    assert len(pixels) > 50
    hsv = np.array([colorsys.rgb_to_hsv(*p) for p in pixels])
    return np.array([360 * np.median(hsv[:, 0]), np.median(hsv[:, 1]), np.median(hsv[:, 2])])


def test_lighting_moves_the_rendered_colours_to_the_edge_of_their_tolerance(rigs):
    nominal, shifted = rigs(), rigs((("lighting", 1.0),))
    # The box as the camera sees it (shading, noise and all): the indicator on it is too small to measure.
    before, after = rendered_hsv(nominal, "box"), rendered_hsv(shifted, "box")
    assert after[0] - before[0] == pytest.approx(HUE_TOLERANCE_DEG, abs=1.5)
    assert after[1] / before[1] == pytest.approx(SATURATION_SCALE[0], abs=0.04)
    assert after[2] / before[2] == pytest.approx(VALUE_SCALE[0], abs=0.04)
    # The ropes' and the indicator's colours, as the model holds them: moved by exactly the tolerance.
    for part in ("rope", "indicator"):
        (h0, s0, v0), (h1, s1, v1) = (colorsys.rgb_to_hsv(*colour_of(world_of(r), part)) for r in (nominal, shifted))
        assert (360 * (h1 - h0), s1 / s0, v1 / v0) == pytest.approx(
            (HUE_TOLERANCE_DEG, SATURATION_SCALE[0], VALUE_SCALE[0]), rel=1e-4), part


def colour_of(world, part: str) -> np.ndarray:
    """The one colour of the geoms named `part` or on bodies whose name starts with it."""
    m = world.model
    colours = {tuple(m.geom_rgba[g][:3]) for g in range(m.ngeom)
               if m.geom(g).name == part or part == "rope" and m.body(m.geom_bodyid[g]).name.startswith("rope")}
    assert len(colours) == 1
    return np.array(colours.pop())


def grasp_where_the_fingers_enclose_the_rope(rig, settings, agent: int = 0) -> np.ndarray:
    """Stand the open gripper over a rope point that its fingers enclose; that point (base frame)."""
    arm, world = rig.agents[agent].arm, world_of(rig)
    T_base_world = np.linalg.inv(world.T_world_base[agent])
    points = rig.truth.rope_points(agent)
    reach = settings.workspace.horizontal_reach(settings.grasp_height) - settings.reach_margin
    for p_world in points[::-1]:  # from the free end, which lies in reach
        p = (T_base_world @ np.append(p_world, 1.0))[:3]
        if not (settings.workspace.min_radius + 0.05 < np.hypot(p[0], p[1]) < reach):
            continue
        grasp = np.array([p[0], p[1], settings.grasp_height])
        arm.move_linear(tool_down_pose(grasp + [0, 0, 0.1]), 0.25)
        arm.move_linear(tool_down_pose(grasp), 0.1)
        if rope_between_fingers(world, agent, arm.gripper_opening) is not None:
            return grasp
    raise AssertionError("no rope point in reach that the fingers enclose")


def test_pull_short_ends_every_motion_holding_the_rope_that_far_before_its_goal(rigs, settings):
    rig = rigs((("pull-short-mm", 10.0),))
    arm, gripper, world = rig.agents[0].arm, rig.agents[0].gripper, world_of(rig)
    grasp = grasp_where_the_fingers_enclose_the_rope(rig, settings)
    assert arm.tcp_pose()[:3, 3] == pytest.approx(grasp, abs=1e-9)  # an empty-handed move ends where asked
    assert gripper.close()
    goal = np.array([grasp[0] * 0.8, grasp[1] * 0.8, settings.pull_height])
    arm.move_linear(tool_down_pose(goal), settings.pull_speed)
    ended = arm.tcp_pose()[:3, 3]
    line = (goal - grasp) / np.linalg.norm(goal - grasp)
    assert np.linalg.norm(goal - ended) == pytest.approx(0.010, abs=1e-9)
    assert (goal - ended) / 0.010 == pytest.approx(line, abs=1e-6)  # short on the pull's own line
    hand = world.model.body("hand0").mocapid[0]  # the world's hand stopped there too
    assert (world.T_world_base[0] @ np.append(ended, 1.0))[:3] == pytest.approx(world.data.mocap_pos[hand], abs=1e-4)
    gripper.open()
    arm.move_linear(tool_down_pose(goal + [0, 0, 0.1]), 0.25)
    assert arm.tcp_pose()[:3, 3] == pytest.approx(goal + [0, 0, 0.1], abs=1e-9)  # let go: full length again


def closes_that_hold(rig, settings, closes: int) -> int:
    gripper = rig.agents[0].gripper
    grasp_where_the_fingers_enclose_the_rope(rig, settings)
    held = 0
    for _ in range(closes):
        held += gripper.close()
        gripper.open()
    return held


def test_grasp_miss_fails_about_one_grasp_in_ten_that_would_hold(rigs, settings):
    assert closes_that_hold(rigs(), settings, 40) == 40  # nominal: the enclosed rope is held every time
    closes = 300
    missed = closes - closes_that_hold(rigs((("grasp-miss", 0.1),)), settings, closes)
    # Binomial(300, 0.1): 30 expected, standard deviation 5.2; this range holds 99.9 % of runs.
    assert 14 <= missed <= 47
