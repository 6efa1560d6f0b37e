"""The MuJoCo world that stands in for the lab: floor, box with its position indicator, one rope per
agent, and per agent a kinematic UR5e, a two-finger gripper and a D455-like camera on its base.

Ropes are explicit capsule chains (MuJoCo 4 has no <composite>) hanging off the box body itself:
the tie is a joint of the kinematic tree, not an equality constraint, which is cheaper and stays
stable when a hand pulls a taut rope. Links bend on two hinges (yaw, pitch) rather than a ball
joint: a rope's twist does not matter here, and it simulated 1.6x faster with the same box paths.
The floor, the box, the rope and their friction, mass and stiffness come from the scenario's
physics (sim_fakes/physics.py).

Contacts are chosen by contype/conaffinity bits (ContactBits): a rope touches the floor, the box,
the other ropes and the robots' bases (pedestal and camera mast), never itself (a rope lying in
waves on the floor does not cross itself, and its own links would be most of the pairs). Arms and
fingers are mocap bodies posed from the UR5e kinematics: they are seen, never collide (a kinematic
arm would push with infinite force, empty-handed moves may jump, and the held rope hangs against the
wrist). A grasp switches on a `connect` between the hand and the rope link between the fingers
(sim_fakes/grasp.py decides whether the fingers enclose it).
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from app.hardware.ur5e import kinematics as ur5e
from sim_fakes.appearance import PLAIN, Appearance
from sim_fakes.physics import Physics
from sim_fakes.scenario import Scenario

TIMESTEP = 0.010  # 8, 10 and 12 ms gave the same box paths to a few mm; 10 ms keeps a margin
ROPE_LINK_LENGTH = 0.15  # 2.5-4.0 m ropes get 17-27 links: fast, still fine enough to grasp
ROPE_JOINT_DAMPING = 0.002  # N m s/rad: calms the light links without slowing a pull
# Constraint stiffness (time constant, damping ratio): MuJoCo wants the time constant at least twice
# the timestep; these are softer still, which keeps a taut rope between a hand and the box stable.
EQUALITY_SOLREF = "0.05 1"
# A hand's grasp is stiffer (MuJoCo's shortest time constant, twice the timestep): the light end
# link of a thin rope gives a soft tie little effective mass, and a 5 N pull stretched it by 4 cm.
GRASP_SOLREF = "0.02 1"
CONTACT_SOLREF = "0.03 1"


class ContactBits:
    """contype/conaffinity bits: a pair collides when one's contype meets the other's conaffinity."""

    FLOOR = 1
    BOX = 2
    BASE = 4  # robot pedestals and camera masts
    FIRST_ROPE = 8  # rope i has the bit FIRST_ROPE << i
    MAX_ROPES = 28

    @staticmethod
    def rope(i: int) -> int:
        return ContactBits.FIRST_ROPE << i

    @staticmethod
    def all_ropes(n: int) -> int:
        return sum(ContactBits.rope(i) for i in range(n))

CAMERA_HEIGHT = 1.0  # camera on a mast at the back of the base, looking down at the floor ahead
CAMERA_BACK = 0.12
CAMERA_PITCH = np.radians(35.0)
CAMERA_FOVY_DEG = 58.0  # D455 depth: about 87 x 58 degrees at 848 x 480
IMAGE_WIDTH, IMAGE_HEIGHT = 848, 480

TCP_OFFSET = 0.17  # flange to the fingertips' centre (Robotiq 2F-85 is about 0.17 m)
HOME_Q = np.array([1.57, -1.6, 1.6, -1.57, -1.57, 0.0])  # IK seed: elbow up, wrist down, facing +y

ARM_RGBA = (0.55, 0.58, 0.62, 1)
FINGER_RGBA = (0.15, 0.15, 0.15, 1)
GLOVE_RGBA = (0.15, 0.35, 0.90, 1)  # study participants wear blue gloves, a colour nothing else has
HUMAN_PARK_HEIGHT = 1.6  # above the cameras (1.0 m, looking down): out of every view


def T_base_camera() -> np.ndarray:
    """Camera-to-base transform, OpenCV camera convention (x right, y down, z forward)."""
    c, s = np.cos(CAMERA_PITCH), np.sin(CAMERA_PITCH)
    z_fwd = np.array([c, 0.0, -s])
    x_right = np.array([0.0, -1.0, 0.0])
    y_down = np.cross(z_fwd, x_right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x_right, y_down, z_fwd])
    T[:3, 3] = [-CAMERA_BACK, 0.0, CAMERA_HEIGHT]
    return T


def rope_path(start: np.ndarray, end: np.ndarray, length: float, n_points: int = 400) -> np.ndarray:
    """A planar wavy path of the given length from start to end: slack lies as a few gentle waves."""
    chord = end - start
    dist = np.linalg.norm(chord)
    normal = np.array([-chord[1], chord[0]]) / dist
    t = np.linspace(0.0, 1.0, n_points)

    def path(amplitude: float, waves: int) -> np.ndarray:
        return start + np.outer(t, chord) + np.outer(amplitude * np.sin(waves * np.pi * t), normal)

    def arc_length(p: np.ndarray) -> float:
        return float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))

    waves = 1
    while True:
        lo, hi = 0.0, length
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if arc_length(path(mid, waves)) < length else (lo, mid)
        if lo <= 0.45 or waves >= 6:
            return path(lo, waves)
        waves += 1


def _quat_yaw(yaw: float) -> str:
    return f"{np.cos(yaw / 2)} 0 0 {np.sin(yaw / 2)}"


def rope_hinge_stiffness(physics: Physics) -> float:
    """N m/rad per hinge: a rope of flexural rigidity EI bent by an angle over one link of length L
    has a curvature of angle / L, so a moment of EI / L per radian."""
    return physics.rope_bend_stiffness / ROPE_LINK_LENGTH


def _rope_xml(i: int, points: np.ndarray, tie_in_box: np.ndarray, physics: Physics) -> str:
    """Nested capsule links following `points` (spacing ROPE_LINK_LENGTH), the first tied to the box.
    The hinges' springs rest at the laid shape (qpos 0)."""
    seg = np.diff(points, axis=0)
    yaws = np.arctan2(seg[:, 1], seg[:, 0])
    k = rope_hinge_stiffness(physics)
    joint = f'damping="{ROPE_JOINT_DAMPING}" armature="0.0002" stiffness="{k}"'
    joints = (f'<joint type="hinge" axis="0 0 1" {joint}/>'
              f'<joint type="hinge" axis="0 1 0" {joint}/>')
    xml = []
    for k, yaw in enumerate(yaws):
        if k == 0:  # in the box's frame, which starts unrotated
            pose = f'pos="{tie_in_box[0]} {tie_in_box[1]} {tie_in_box[2]}" quat="{_quat_yaw(yaw)}"'
        else:
            pose = f'pos="{ROPE_LINK_LENGTH} 0 0" quat="{_quat_yaw(yaw - yaws[k - 1])}"'
        xml.append(
            f'<body name="rope{i}_{k}" {pose}>{joints}'
            f'<geom class="rope{i}" fromto="0 0 0 {ROPE_LINK_LENGTH} 0 0"/>'
        )
    return "".join(xml) + "</body>" * len(yaws)


def _resample(path: np.ndarray, spacing: float) -> np.ndarray:
    """Points along `path` at equal arc-length spacing."""
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    n = int(s[-1] // spacing)
    targets = np.arange(n + 1) * spacing
    return np.column_stack([np.interp(targets, s, path[:, 0]), np.interp(targets, s, path[:, 1])])


@dataclass(frozen=True)
class RopeLayout:
    attach_box: np.ndarray  # tie point in the box frame
    points: np.ndarray  # link start points in the world (x, y)


def layout_ropes(scenario: Scenario) -> list[RopeLayout]:
    depth, width, height = scenario.box_size
    box = np.array(scenario.box_xy)
    layouts = []
    for agent, length, end in zip(scenario.agents, scenario.rope_lengths, scenario.rope_end_xy):
        to_agent = np.array([agent.x, agent.y]) - box
        # Tie point on the box's rim towards the agent, low on the side so pulls do not tip it.
        scale = 1.0 / max(abs(to_agent[0]) / (depth / 2), abs(to_agent[1]) / (width / 2))
        rim = to_agent * scale
        start = box + rim
        path = rope_path(start, np.array(end), length)
        layouts.append(
            RopeLayout(
                attach_box=np.array([rim[0], rim[1], scenario.physics.rope_radius_m - height / 2]),
                points=_resample(path, ROPE_LINK_LENGTH),
            )
        )
    return layouts


def _human_xml(n_ropes: int, rope_links: list[int]) -> tuple[str, list[str]]:
    """A gloved hand with its forearm rising above it, and its (inactive) grasps on every rope link."""
    body = (f'<body name="human_hand" mocap="true" pos="0 0 {HUMAN_PARK_HEIGHT}">'
            f'<geom class="glove" type="sphere" size="0.045"/>'
            f'<geom class="glove" type="capsule" size="0.035" fromto="0 0 0 0 0 0.6"/></body>')
    equalities = [f'<connect name="human_{r}_{k}" body1="human_hand" body2="rope{r}_{k}" anchor="0 0 0" '
                  f'active="false"/>' for r in range(n_ropes) for k in range(rope_links[r])]
    return body, equalities


def build_mjcf(scenario: Scenario, with_human: bool = False, appearance: Appearance = PLAIN) -> str:
    look = appearance  # light, floor, colours and shadows: sim_fakes/appearance.py
    depth, width, height = scenario.box_size
    bx, by = scenario.box_xy
    ropes = layout_ropes(scenario)
    T_cam = T_base_camera()
    bodies, equalities, cameras = [], [], []
    physics = scenario.physics
    rope_bodies = "".join(_rope_xml(i, layout.points, layout.attach_box, physics) for i, layout in enumerate(ropes))
    if len(ropes) > ContactBits.MAX_ROPES:
        raise ValueError(f"the world has contact bits for {ContactBits.MAX_ROPES} ropes, not {len(ropes)}")
    bits = ContactBits
    every_rope = bits.all_ropes(len(ropes))
    for i, agent in enumerate(scenario.agents):
        T_world_cam = agent.T_world_base() @ T_cam
        x_axis = T_world_cam[:3, 0]
        y_axis_mj = -T_world_cam[:3, 1]  # MuJoCo cameras look down -z with y up
        p = T_world_cam[:3, 3]
        cameras.append(
            f'<camera name="cam{i}" pos="{p[0]} {p[1]} {p[2]}" fovy="{CAMERA_FOVY_DEG}" '
            f'xyaxes="{x_axis[0]} {x_axis[1]} {x_axis[2]} {y_axis_mj[0]} {y_axis_mj[1]} {y_axis_mj[2]}"/>'
        )
        # Base pedestal and camera mast: fixed, ropes catch on them. Arm link capsules, hand and
        # fingers: kinematic (mocap) and collision-free.
        bodies.append(
            f'<body name="base{i}" pos="{agent.x} {agent.y} 0" quat="{_quat_yaw(agent.yaw)}">'
            f'<geom name="base{i}" class="base" type="cylinder" size="0.075 0.045" pos="0 0 0.045"/>'
            f'<geom name="mast{i}" class="base" type="box" size="0.02 0.02 {CAMERA_HEIGHT / 2}" '
            f'pos="{-CAMERA_BACK - 0.04} 0 {CAMERA_HEIGHT / 2}"/></body>'
        )
        for k in range(6):
            bodies.append(
                f'<body name="arm{i}_link{k}" mocap="true"><geom class="arm" type="capsule" '
                f'size="0.035" fromto="0 0 0 0 0 0.01"/></body>'
            )
        bodies.append(
            f'<body name="hand{i}" mocap="true">'
            f'<geom class="arm" type="cylinder" size="0.04 0.03" pos="0 0 {-TCP_OFFSET + 0.03}"/></body>'
        )
        for side in (0, 1):
            bodies.append(
                f'<body name="finger{i}_{side}" mocap="true"><geom class="finger" type="box" '
                f'size="0.006 0.012 0.05" pos="0 0 -0.03"/></body>'
            )
        for r in range(len(ropes)):
            for k in range(len(ropes[r].points) - 1):
                equalities.append(
                    f'<connect name="grasp{i}_{r}_{k}" body1="hand{i}" body2="rope{r}_{k}" '
                    f'anchor="0 0 0" active="false" solref="{GRASP_SOLREF}"/>'
                )
    if with_human:
        body, grasps = _human_xml(len(ropes), [len(r.points) - 1 for r in ropes])
        bodies.append(body)
        equalities.extend(grasps)
    rgba = lambda c: " ".join(str(v) for v in c)
    rope_classes = "".join(
        f'<default class="rope{i}"><geom type="capsule" size="{physics.rope_radius_m}" '
        f'mass="{physics.rope_mass_per_m * ROPE_LINK_LENGTH}" rgba="{rgba(look.rope_rgba)}" '
        f'solref="{CONTACT_SOLREF}" friction="{physics.rope_floor_friction}" contype="{bits.rope(i)}" '
        f'conaffinity="{bits.FLOOR | bits.BOX | bits.BASE | (every_rope & ~bits.rope(i))}"/></default>'
        for i in range(len(ropes)))
    return f"""
<mujoco model="deri-world">
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic"/>
  <visual>
    <global offwidth="{IMAGE_WIDTH}" offheight="{IMAGE_HEIGHT}"/>
    {look.quality_xml()}{look.headlight_xml()}
    <map znear="0.01" zfar="50"/>
  </visual>
  <asset>
    {look.floor_asset_xml()}
  </asset>
  <default>
    <equality solref="{EQUALITY_SOLREF}"/>
    {rope_classes}
    <default class="base"><geom rgba="{rgba(ARM_RGBA)}" contype="{bits.BASE}" conaffinity="{every_rope}"/></default>
    <default class="arm"><geom rgba="{rgba(ARM_RGBA)}" contype="0" conaffinity="0"/></default>
    <default class="finger"><geom rgba="{rgba(FINGER_RGBA)}" contype="0" conaffinity="0"/></default>
    <default class="glove"><geom rgba="{rgba(GLOVE_RGBA)}" contype="0" conaffinity="0"/></default>
  </default>
  <worldbody>
    {look.light_xml()}
    <!-- MuJoCo takes the larger friction of a pair: the floor's is nil, so the rope's and the box's decide -->
    <geom name="floor" type="plane" size="12 12 0.1" material="floor" contype="{bits.FLOOR}"
          conaffinity="{bits.BOX | every_rope}" friction="0 0.005 0.0001"/>
    <body name="box" pos="{bx} {by} {height / 2}">
      <freejoint/>
      <geom name="box" type="box" size="{depth / 2} {width / 2} {height / 2}" mass="{physics.box_mass_kg}"
            rgba="{rgba(look.box_rgba)}" friction="{physics.box_floor_friction}"
            contype="{bits.BOX}" conaffinity="{bits.FLOOR | every_rope}"/>
      <geom name="indicator" type="cylinder" size="0.025 0.002" pos="0 0 {height / 2 + 0.002}"
            rgba="{rgba(look.indicator_rgba)}" contype="0" conaffinity="0" mass="0.001"/>
      {rope_bodies}
    </body>
    {''.join(cameras)}
    {''.join(bodies)}
  </worldbody>
  <equality>{''.join(equalities)}</equality>
</mujoco>"""


class SimulationDiverged(RuntimeError):
    """The physics blew up: a bug in the fake world, never a user error."""


class SimWorld:
    """One MuJoCo model and its state for one scenario; the fakes act on it."""

    def __init__(self, scenario: Scenario, with_human: bool = False, extend=None, appearance: Appearance = PLAIN):
        self.scenario = scenario
        self.appearance = appearance
        xml = build_mjcf(scenario, with_human, appearance)
        # extend(spec) -> spec adds to the world before it compiles (the calibration scene's boards).
        self.model = mujoco.MjModel.from_xml_string(xml) if extend is None else \
            extend(mujoco.MjSpec.from_string(xml)).compile()
        self.actors: list = []  # callables run every physics step, e.g. the simulated human
        self.data = mujoco.MjData(self.model)
        self.n_agents = len(scenario.agents)
        self.T_world_base = [a.T_world_base() for a in scenario.agents]
        self.rope_links = [
            [self.model.body(f"rope{r}_{k}").id for k in range(self._count(f"rope{r}_"))]
            for r in range(self.n_agents)
        ]
        self.box_body = self.model.body("box").id
        self._mocap = {
            name: self.model.body(name).mocapid[0]
            for name in (self.model.body(b).name for b in range(self.model.nbody))
            if self.model.body(name).mocapid[0] >= 0
        }
        mujoco.mj_forward(self.model, self.data)

    def _count(self, prefix: str) -> int:
        return sum(1 for b in range(self.model.nbody) if self.model.body(b).name.startswith(prefix))

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def physics(self) -> Physics:
        return self.scenario.physics

    def equality_force(self, eq: int) -> float:
        """The magnitude of the force an active equality constraint exerted in the last step (N)."""
        d = self.data
        rows = (d.efc_type[:d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY) & (d.efc_id[:d.nefc] == eq)
        return float(np.linalg.norm(d.efc_force[:d.nefc][rows]))

    def step(self, seconds: float, on_step=None) -> None:
        """Advance physics by `seconds`; on_step(t) runs before each step (moving mocap bodies)."""
        n = max(1, int(round(seconds / self.model.opt.timestep)))
        for _ in range(n):
            if on_step is not None:
                on_step(self.data.time)
            for actor in self.actors:
                actor(self.data.time)
            mujoco.mj_step(self.model, self.data)
        # MuJoCo resets the state by itself when it diverges; its warning counter is what tells.
        if self.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number > 0 or not np.all(np.isfinite(self.data.qpos)):
            raise SimulationDiverged(f"the simulation diverged at t = {self.data.time:.2f} s")

    def set_mocap(self, name: str, T_world: np.ndarray) -> None:
        idx = self._mocap[name]
        self.data.mocap_pos[idx] = T_world[:3, 3]
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(T_world[:3, :3]).ravel())
        self.data.mocap_quat[idx] = quat

    def body_pose(self, body_id: int) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.data.xmat[body_id].reshape(3, 3)
        T[:3, 3] = self.data.xpos[body_id]
        return T

    def box_position(self) -> np.ndarray:
        """The true position of the box's centre in the world."""
        return self.data.xpos[self.box_body].copy()

    def rope_points(self, rope: int) -> np.ndarray:
        """World positions of the rope's link start points plus its free end."""
        ids = self.rope_links[rope]
        pts = [self.data.xpos[b].copy() for b in ids]
        T_last = self.body_pose(ids[-1])
        pts.append((T_last @ np.array([ROPE_LINK_LENGTH, 0, 0, 1]))[:3])
        return np.array(pts)

    def nearest_rope_link(self, point: np.ndarray) -> tuple[float, int, int, float]:
        """(distance, rope, link, position along the link) of the rope axis point nearest `point`."""
        best = (np.inf, -1, -1, 0.0)
        for rope, links in enumerate(self.rope_links):
            for k, body in enumerate(links):
                R, origin = self.data.xmat[body].reshape(3, 3), self.data.xpos[body]
                s = float(np.clip((point - origin) @ R[:, 0], 0.0, ROPE_LINK_LENGTH))
                dist = float(np.linalg.norm(point - (origin + s * R[:, 0])))
                if dist < best[0]:
                    best = (dist, rope, k, s)
        return best

    def tie(self, equality: str, hand: str, rope: int, link: int, along: float) -> int:
        """Switch on a hand-to-link `connect` at the link point `along` it, anchored where the hand is
        now, so nothing jumps. Returns the equality id for untie()."""
        m, d = self.model, self.data
        eq, hand_id, body = m.equality(equality).id, m.body(hand).id, self.rope_links[rope][link]
        point = d.xpos[body] + along * d.xmat[body].reshape(3, 3)[:, 0]
        m.eq_data[eq, 0:3] = d.xmat[hand_id].reshape(3, 3).T @ (point - d.xpos[hand_id])  # hand frame
        m.eq_data[eq, 3:6] = [along, 0.0, 0.0]  # link frame
        d.eq_active[eq] = 1
        return eq

    def untie(self, eq: int) -> None:
        self.data.eq_active[eq] = 0

    def pose_arm(self, agent: int, q: np.ndarray, gripper_opening: float) -> None:
        """Place agent's link capsules, hand and fingers for joint angles q."""
        T_wb = self.T_world_base[agent]
        frames = ur5e.joint_frames(q)
        points = [T_wb @ F for F in frames]
        for k in range(6):
            a, b = points[k][:3, 3], points[k + 1][:3, 3]
            self._place_capsule(f"arm{agent}_link{k}", a, b)
        T_tcp = points[-1] @ _tcp_transform()
        self.set_mocap(f"hand{agent}", T_tcp)
        for side, sign in ((0, 1.0), (1, -1.0)):
            T_f = T_tcp.copy()
            T_f[:3, 3] += sign * (gripper_opening / 2) * T_tcp[:3, 1]
            self.set_mocap(f"finger{agent}_{side}", T_f)

    def _place_capsule(self, name: str, a: np.ndarray, b: np.ndarray) -> None:
        body = self.model.body(name)
        geom = body.geomadr[0]
        length = max(np.linalg.norm(b - a), 1e-3)
        z = (b - a) / length
        x = np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        T = np.eye(4)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
        T[:3, 3] = a
        self.set_mocap(name, T)
        self.model.geom_size[geom][1] = length / 2
        self.model.geom_pos[geom] = [0.0, 0.0, length / 2]


def _tcp_transform() -> np.ndarray:
    T = np.eye(4)
    T[2, 3] = TCP_OFFSET
    return T
