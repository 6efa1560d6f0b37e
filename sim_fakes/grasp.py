"""How two fingers hold a rope in the MuJoCo world, whichever device moves them: the fake gripper
(--fake, sim_fakes/gripper.py) or the real Robotiq client on the emulated URCap, its fingers in the
world that follows the emulated arm (--robot ur5e --camera fake, sim_fakes/world_follower.py).

A closing takes a rope only when the fingers enclose it at the moment they start to close
(rope_between_fingers): the rope's axis must pass between the two pads, inside their width and
height, and neither pad may come down on a rope (a rope lying along the closing direction is under
the pads, not between them). A tool that keeps one yaw therefore misses ropes that run along its
closing axis. A held rope is tied to the hand by an equality `connect` (declared inactive for every
hand/link pair in the model), anchored where the rope lies so that nothing jumps. The fingers hold it
by friction, so a pull harder than HOLD_FORCE_N makes the rope slide through them towards its free
end; a rope whose end slides out is lost. `miss_rate` makes a grasp that would hold fail anyway, as
the paper saw the real gripper miss the rope now and then.
"""

from __future__ import annotations

from dataclasses import dataclass
from collections.abc import Callable

import numpy as np

from sim_fakes.world import ROPE_LINK_LENGTH, SimWorld

OPEN_WIDTH = 0.085  # Robotiq 2F-85 stroke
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


class FingerHold:
    """One agent's fingers on the world's ropes: which rope a closing takes, the tie that holds it,
    its slide under a pull over HOLD_FORCE_N, and letting go.

    `miss_rate`: the probability that a grasp which would hold fails anyway, drawn from `rng` (by
    default a stream of the scenario's seed and the agent, so runs repeat); a draw is made only for a
    grasp that would hold. `on_lost()` runs once when the rope's free end slides out of the fingers.
    """

    def __init__(self, world: SimWorld, agent: int, miss_rate: float = 0.0, rng: np.random.Generator | None = None,
                 on_lost: Callable[[], None] | None = None):
        if not 0.0 <= miss_rate <= 1.0:
            raise ValueError(f"miss_rate must lie in [0, 1], not {miss_rate}")
        self.world, self.agent = world, agent
        self.miss_rate = miss_rate
        self.rng = rng if rng is not None else np.random.default_rng([world.scenario.seed, agent, MISS_STREAM])
        self.on_lost = on_lost
        self.held: int | None = None  # equality id while holding a rope link
        self.grip: RopeGrip | None = None
        self.slipped_m = 0.0  # how far the held rope has slid through the fingers

    def closing_on(self, opening: float) -> RopeGrip | None:
        """The rope the fingers, `opening` wide where the hand is now (the world's kinematics up to
        date), take when they close: the one they enclose, unless this grasp misses."""
        grip = rope_between_fingers(self.world, self.agent, opening)
        if grip is not None and self.miss_rate > 0.0 and self.rng.random() < self.miss_rate:
            return None  # the rope slips out as the fingers close
        return grip

    def hold(self, grip: RopeGrip) -> None:
        """Tie the rope of `grip` to the hand. The rope may have moved a little while the fingers
        closed: the tie is at the point of its link nearest the fingers' centre now."""
        w = self.world
        hand = w.model.body(f"hand{self.agent}").id
        body = w.rope_links[grip.rope][grip.link]
        along = float(np.clip((w.data.xpos[hand] - w.data.xpos[body]) @ w.data.xmat[body].reshape(3, 3)[:, 0],
                              0.0, ROPE_LINK_LENGTH))
        self.grip = RopeGrip(grip.rope, grip.link, along)
        self.held = w.tie(f"grasp{self.agent}_{grip.rope}_{grip.link}", f"hand{self.agent}", grip.rope,
                          grip.link, along)
        if self._watch not in w.actors:
            w.actors.append(self._watch)

    def release(self) -> None:
        if self.held is not None:
            self.world.untie(self.held)
        self.held, self.grip = None, None
        if self._watch in self.world.actors:
            self.world.actors.remove(self._watch)

    def _watch(self, _time: float) -> None:
        """Every physics step while holding: a pull over HOLD_FORCE_N slides the rope through the
        fingers by the stretch of the tie, the hand keeping its point and the rope giving more of
        itself towards the free end."""
        if self.held is None or self.world.equality_force(self.held) <= HOLD_FORCE_N:
            return
        w, grip = self.world, self.grip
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
            # The watch stays among the world's actors (it is being iterated now) until release().
            self.held, self.grip = None, None
            if self.on_lost is not None:
                self.on_lost()
            return
        link = int(position // ROPE_LINK_LENGTH)
        along = position - link * ROPE_LINK_LENGTH
        eq = m.equality(f"grasp{self.agent}_{grip.rope}_{link}").id
        m.eq_data[eq, 0:3] = m.eq_data[self.held, 0:3]  # the fingers' point in the hand stays
        m.eq_data[eq, 3:6] = [along, 0.0, 0.0]
        d.eq_active[eq] = 1
        self.held, self.grip = eq, RopeGrip(grip.rope, link, along)
