"""A two-finger gripper in the MuJoCo world: it holds a rope only when its fingers enclose it.

Closing judges the fingers' geometry at the moment they start to close (rope_between_fingers): the
rope's axis must pass between the two pads, inside their width and height, and neither pad may
come down on a rope (a rope lying along the closing direction is under the pads, not between them).
A tool that keeps one yaw therefore misses ropes that run along its closing axis.
A held rope is tied to the hand by an equality `connect` (declared inactive for every hand/link pair
in the model), anchored where the rope lies so that nothing jumps. The fingers hold it by friction,
so a pull harder than HOLD_FORCE_N makes the rope slide through them towards its free end; a rope
whose end slides out is lost. `miss_rate` makes a grasp that would hold fail anyway, as the paper
saw the real gripper miss the rope now and then.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from app.hardware.interfaces import Gripper
from sim_fakes.arm import FakeArm
from sim_fakes.world import ROPE_LINK_LENGTH, SimWorld

# The WorldGripper's rule (sim_fakes/world_follower.py): rope axis within this of the fingers' centre (m)
GRASP_TOLERANCE = 0.02
FINGER_TIME = 0.3  # seconds to open or close
OPEN_WIDTH = 0.085  # Robotiq 2F-85 stroke
CLOSED_WIDTH = 0.016  # on the nominal 16 mm rope; a FakeGripper stops on its world's rope
EMPTY_WIDTH = 0.0  # closed on nothing
# Robotiq 2F-85: grip force 20-235 N (Robotiq 2F-85 & 2F-140 instruction manual, specifications).
# At the low end, with a friction of 0.5 between its pads and a textile rope (our estimate), two
# pads hold 2 x 0.5 x 20 N before the rope slides.
HOLD_FORCE_N = 2 * 0.5 * 20.0
MISS_STREAM = 0x315  # the misses' own random stream per scenario seed and agent
SAMPLE_SPACING = 0.002  # m between the rope-axis points tested against the fingers


@dataclass(frozen=True)
class RopeGrip:
    """Where a rope lies between the fingers: rope, link, and the point's distance along the link."""

    rope: int
    link: int
    along: float


def _finger_geometry(world: SimWorld, agent: int) -> tuple[float, float, float, float]:
    """The pads' half sizes (x across the gap's width, y along the closing axis, z) and their
    centre's height along the tool axis, in the TCP frame (the finger bodies sit at the TCP)."""
    geom = world.model.body(f"finger{agent}_0").geomadr[0]
    hx, hy, hz = world.model.geom_size[geom]
    return float(hx), float(hy), float(hz), float(world.model.geom_pos[geom][2])


def rope_between_fingers(world: SimWorld, agent: int, opening: float) -> RopeGrip | None:
    """The rope point between the agent's fingers, opened `opening` wide, if they enclose a rope."""
    hx, hy, hz, zc = _finger_geometry(world, agent)
    r = world.physics.rope_radius_m
    d = world.data
    hand = world.model.body(f"hand{agent}").id
    R_hand, p_hand = d.xmat[hand].reshape(3, 3), d.xpos[hand]
    s = np.arange(0.0, ROPE_LINK_LENGTH + 1e-9, SAMPLE_SPACING)
    best, landed = None, False
    for rope, links in enumerate(world.rope_links):
        origins = d.xpos[links]
        axes = d.xmat[links].reshape(-1, 3, 3)[:, :, 0]
        near = np.linalg.norm(origins - p_hand, axis=1) < ROPE_LINK_LENGTH + OPEN_WIDTH + 0.1
        if not near.any():
            continue
        idx = np.flatnonzero(near)
        points = origins[idx, None, :] + s[None, :, None] * axes[idx, None, :]  # (links, samples, 3)
        local = (points - p_hand) @ R_hand  # in the TCP frame
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        in_height = np.abs(z - zc) <= hz
        # A pad at +-opening/2 on the closing axis (y) coming down on the rope: its axis under the
        # pad. A rope only touching a pad's edge rolls off it into the gap.
        under_pad = (np.abs(np.abs(y) - opening / 2) <= hy) & (np.abs(x) <= hx)
        landed |= bool((in_height & under_pad).any())
        between = in_height & (np.abs(x) <= hx) & (np.abs(y) <= opening / 2 - hy - r)
        if between.any():
            score = np.where(between, x**2 + y**2, np.inf)
            k, j = np.unravel_index(np.argmin(score), score.shape)
            if best is None or score[k, j] < best[0]:
                best = (score[k, j], RopeGrip(rope, int(idx[k]), float(s[j])))
    if landed or best is None:
        return None
    return best[1]


class FakeGripper(Gripper):
    """`miss_rate`: the probability that a grasp which would hold fails anyway, drawn from `rng`
    (by default a stream of the scenario's seed and the agent, so runs repeat)."""

    def __init__(self, world: SimWorld, arm: FakeArm, miss_rate: float = 0.0, rng: np.random.Generator | None = None):
        if not 0.0 <= miss_rate <= 1.0:
            raise ValueError(f"miss_rate must lie in [0, 1], not {miss_rate}")
        self.world = world
        self.arm = arm
        self.agent = arm.agent
        self.miss_rate = miss_rate
        self.rng = rng if rng is not None else np.random.default_rng([world.scenario.seed, arm.agent, MISS_STREAM])
        self.held: int | None = None  # equality id while holding a rope link
        self._grip: RopeGrip | None = None
        self.slipped_m = 0.0  # how far the held rope has slid through the fingers

    def _animate(self, width: float) -> None:
        self.arm.gripper_opening = width
        self.world.pose_arm(self.agent, self.arm.q, width)
        self.world.step(FINGER_TIME)

    def close(self) -> bool:
        if self.held is not None:
            return True
        # The fingers where the arm put them: an instant (empty-handed) move poses the mocap bodies
        # without a physics step.
        mujoco.mj_kinematics(self.world.model, self.world.data)
        grip = rope_between_fingers(self.world, self.agent, self.arm.gripper_opening)
        if grip is not None and self.miss_rate > 0.0 and self.rng.random() < self.miss_rate:
            grip = None  # the rope slips out as the fingers close
        self._animate(self.world.physics.rope_diameter_m if grip is not None else EMPTY_WIDTH)
        if grip is not None:
            self._hold(grip)
            self.world.actors.append(self._watch)
        return self.held is not None

    def _hold(self, grip: RopeGrip) -> None:
        # The rope moved little while the fingers closed; tie at the point of its link nearest the
        # fingers' centre now.
        w = self.world
        hand = w.model.body(f"hand{self.agent}").id
        body = w.rope_links[grip.rope][grip.link]
        along = float(np.clip((w.data.xpos[hand] - w.data.xpos[body]) @ w.data.xmat[body].reshape(3, 3)[:, 0],
                              0.0, ROPE_LINK_LENGTH))
        self._grip = RopeGrip(grip.rope, grip.link, along)
        self.held = w.tie(f"grasp{self.agent}_{grip.rope}_{grip.link}", f"hand{self.agent}", grip.rope,
                          grip.link, along)

    def _watch(self, _time: float) -> None:
        """Every physics step while holding: a pull over HOLD_FORCE_N slides the rope through the
        fingers by the stretch of the tie, the hand keeping its point and the rope giving more of
        itself towards the free end."""
        if self.held is None or self.world.equality_force(self.held) <= HOLD_FORCE_N:
            return
        w, grip = self.world, self._grip
        m, d = w.model, w.data
        hand = m.body(f"hand{self.agent}").id
        body = w.rope_links[grip.rope][grip.link]
        held_hand = d.xpos[hand] + d.xmat[hand].reshape(3, 3) @ m.eq_data[self.held, 0:3]
        held_rope = d.xpos[body] + d.xmat[body].reshape(3, 3) @ m.eq_data[self.held, 3:6]
        slide = float(np.linalg.norm(held_hand - held_rope))
        self.slipped_m += slide
        position = grip.link * ROPE_LINK_LENGTH + grip.along + slide
        n_links = len(w.rope_links[grip.rope])
        w.untie(self.held)
        if position >= n_links * ROPE_LINK_LENGTH:  # the free end slid out of the fingers
            self.held, self._grip = None, None
            return
        link = int(position // ROPE_LINK_LENGTH)
        along = position - link * ROPE_LINK_LENGTH
        eq = m.equality(f"grasp{self.agent}_{grip.rope}_{link}").id
        m.eq_data[eq, 0:3] = m.eq_data[self.held, 0:3]  # the fingers' point in the hand stays
        m.eq_data[eq, 3:6] = [along, 0.0, 0.0]
        d.eq_active[eq] = 1
        self.held, self._grip = eq, RopeGrip(grip.rope, link, along)

    def open(self) -> None:
        if self.held is not None:
            self.world.untie(self.held)
            self.held = None
            self._grip = None
        if self._watch in self.world.actors:
            self.world.actors.remove(self._watch)
        self._animate(OPEN_WIDTH)

    def is_grasping(self) -> bool:
        return self.held is not None
