"""Each scenario's physics is drawn within the ranges, repeats with its seed, and is what the world's
MuJoCo model is built from."""

from dataclasses import fields, replace

import numpy as np
import pytest

from sim_fakes.physics import NOMINAL, RANGES, Physics, draw_physics, physics_for_seed
from sim_fakes.scenario import draw_distant_scenario, draw_fixed_position_scenario, draw_scenario
from sim_fakes.world import ROPE_LINK_LENGTH, SimWorld, rope_hinge_stiffness

NAMES = [f.name for f in fields(Physics)]


def test_ranges_name_every_parameter_and_hold_the_nominal_values():
    assert set(RANGES) == set(NAMES)
    for name in NAMES:
        lo, hi = RANGES[name]
        assert 0 < lo < hi
        assert lo <= getattr(NOMINAL, name) <= hi, name
    assert RANGES["rope_diameter_m"] == (0.008, 0.016)  # real ropes of 8-16 mm


def test_drawn_physics_lies_within_the_ranges_and_spreads_over_them():
    drawn = [draw_physics(np.random.default_rng(seed)) for seed in range(300)]
    for name in NAMES:
        values = np.array([getattr(p, name) for p in drawn])
        lo, hi = RANGES[name]
        assert np.all((values >= lo) & (values <= hi)), name
        assert values.max() - values.min() > 0.5 * (hi - lo) or name in ("rope_mass_per_m", "rope_bend_stiffness"), name
        assert len(set(values)) == len(values), name  # not one value for all


def test_physics_repeats_with_the_seed_and_differs_between_seeds():
    assert physics_for_seed(7) == physics_for_seed(7)
    assert physics_for_seed(7) != physics_for_seed(8)
    assert draw_scenario(7).physics == physics_for_seed(7)
    assert draw_fixed_position_scenario(7).physics == physics_for_seed(7)
    assert draw_distant_scenario(7, 0).physics == physics_for_seed(7)


def _rope_geom(world: SimWorld, rope: int, link: int) -> int:
    return world.model.body(f"rope{rope}_{link}").geomadr[0]


@pytest.mark.parametrize("seed", [3, 11])
def test_the_world_model_carries_the_scenario_physics(seed):
    scenario = draw_scenario(seed)
    world = SimWorld(scenario)
    m, p = world.model, scenario.physics
    box = m.geom("box").id
    assert m.geom_friction[box][0] == pytest.approx(p.box_floor_friction)
    assert m.body_mass[world.box_body] == pytest.approx(p.box_mass_kg + 0.001)  # and its 1 g position indicator
    for rope in range(world.n_agents):
        for link in (1, len(world.rope_links[rope]) - 1):
            g = _rope_geom(world, rope, link)
            assert m.geom_size[g][0] == pytest.approx(p.rope_diameter_m / 2)
            assert m.geom_friction[g][0] == pytest.approx(p.rope_floor_friction)
            assert m.body_mass[world.rope_links[rope][link]] == pytest.approx(p.rope_mass_per_m * ROPE_LINK_LENGTH)
            joints = range(m.body_jntadr[world.rope_links[rope][link]],
                           m.body_jntadr[world.rope_links[rope][link]] + m.body_jntnum[world.rope_links[rope][link]])
            for j in joints:
                assert m.jnt_stiffness[j] == pytest.approx(p.rope_bend_stiffness / ROPE_LINK_LENGTH)
    # The floor's own friction is nil, so a rope's or the box's decides each contact with it.
    assert m.geom_friction[m.geom("floor").id][0] == 0.0


def test_a_replaced_physics_value_reaches_the_model():
    scenario = draw_scenario(3)
    heavy = replace(scenario, physics=replace(scenario.physics, box_mass_kg=1.7, rope_bend_stiffness=0.02))
    world = SimWorld(heavy)
    assert world.model.body_mass[world.box_body] == pytest.approx(1.701)
    assert rope_hinge_stiffness(heavy.physics) == pytest.approx(0.02 / ROPE_LINK_LENGTH)
    j = world.model.body_jntadr[world.rope_links[0][2]]
    assert world.model.jnt_stiffness[j] == pytest.approx(0.02 / ROPE_LINK_LENGTH)


def test_a_stiffer_rope_bends_less_where_it_is_dragged():
    """The stiffness acts: the rope's last link dragged sideways by its inner end; the free end
    follows the drag more the less the rope bends at the hand."""
    def free_end_travel(stiffness: float) -> float:
        scenario = draw_scenario(3)
        world = SimWorld(replace(scenario, physics=replace(scenario.physics, rope_bend_stiffness=stiffness)),
                         with_human=True)
        last = len(world.rope_links[0]) - 1
        body = world.rope_links[0][last]
        T = np.eye(4)
        T[:3, 3] = world.data.xpos[body]
        world.set_mocap("human_hand", T)
        world.step(0.01)
        world.tie(f"human_0_{last}", "human_hand", 0, last, 0.0)
        end_before = world.rope_points(0)[-1]
        sideways = np.cross([0.0, 0.0, 1.0], world.data.xmat[body].reshape(3, 3)[:, 0])
        start = T[:3, 3].copy()
        for k in range(1, 41):  # 0.3 m in 1 s
            T[:3, 3] = start + sideways * 0.3 * k / 40
            world.set_mocap("human_hand", T)
            world.step(0.025)
        return float(np.linalg.norm(world.rope_points(0)[-1] - end_before))
    assert free_end_travel(0.05) > 1.5 * free_end_travel(0.0005)
