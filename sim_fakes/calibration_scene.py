"""The fake world dressed for calibration: a ChArUco plate on every gripper, a ChArUco poster that
can be laid on the floor, the rope, box and indicator shown or hidden one at a time, and a gloved hand
(the simulated partner's) that can be held in view.

The board images are drawn by OpenCV at run time into a temporary folder and loaded as MuJoCo
textures. MuJoCo maps a 2-D texture onto a box's -z face mirrored left to right, so the file holds
the mirror image and the camera sees the board the right way round (a mirrored ChArUco board is
not detected at all).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import mujoco
import numpy as np

from app.core.frames import Frame
from app.hardware.motion_guard import MotionGuard
from app.core.ur5e import tool_down_pose
from calibration.charuco import FLOOR_BOARD, GRIPPER_BOARD, BoardSpec
from calibration.devices import AgentDevices, CalibrationDevices, tcp_offset_transform
from calibration.stage import Stage
from sim_fakes.arm import FakeArm
from sim_fakes.camera import FakeRGBDCamera, camera_intrinsics
from sim_fakes.gripper import FakeGripper
from sim_fakes.scenario import draw_scenario
from sim_fakes.world import GLOVE_RGBA, IMAGE_HEIGHT, IMAGE_WIDTH, TCP_OFFSET, SimWorld, T_base_camera

TEXTURE_PX_PER_M = 3000  # about 1 texel per 0.3 mm: far finer than the camera resolves
BOARD_THICKNESS = 0.004
PLATE_TILT = np.radians(35.0)  # the plate faces the camera (35 degrees down) when the tool points down
PLATE_GAP = 0.02  # between the fingertips and the plate's edge
# On a side bracket: hanging straight below the fingers, the UR5e's upper arm hides it from the mast camera.
PLATE_SIDE = -0.18
PARKED = np.array([0.0, 0.0, -2.0])  # below the floor: out of every view
GLOVE_HELD = (0.3, 0.2)  # m from the box towards the agents, and above the floor: where a hand is shown


def T_tcp_plate(spec: BoardSpec = GRIPPER_BOARD) -> np.ndarray:
    """The plate geom in the TCP frame: long side along the TCP's y, hanging below the fingertips on a
    side bracket, its -z face (the textured one) towards the camera on the base mast."""
    c, s = np.cos(PLATE_TILT), np.sin(PLATE_TILT)
    z = np.array([c, 0.0, s])
    x = np.array([0.0, 1.0, 0.0])
    y = np.cross(z, x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, z])
    T[:3, 3] = (PLATE_GAP + spec.size_m()[1] / 2) * y + PLATE_SIDE * x
    return T


def _add_board_texture(spec: mujoco.MjSpec, name: str, board: BoardSpec, folder: Path) -> None:
    path = folder / f"{name}.png"
    cv2.imwrite(str(path), cv2.flip(board.image(TEXTURE_PX_PER_M), 1))
    spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D, file=str(path))
    material = spec.add_material(name=name)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = name


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


class CalibrationScene:
    """One fake world with its arms, grippers and cameras, ready for the wizard."""

    def __init__(self, n_agents: int, seed: int, guard: MotionGuard, retreat_xyz=(0.0, 0.5, 0.4)):
        self._textures = tempfile.TemporaryDirectory(prefix="deri-charuco-")
        folder = Path(self._textures.name)
        plate = T_tcp_plate()

        def extend(spec: mujoco.MjSpec) -> mujoco.MjSpec:
            _add_board_texture(spec, "gripper_board", GRIPPER_BOARD, folder)
            _add_board_texture(spec, "floor_board", FLOOR_BOARD, folder)
            w, h = GRIPPER_BOARD.size_m()
            for i in range(n_agents):
                spec.body(f"hand{i}").add_geom(
                    name=f"gripper_board{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                    size=[w / 2, h / 2, BOARD_THICKNESS / 2], pos=plate[:3, 3], quat=_quat(plate[:3, :3]),
                    material="gripper_board", contype=0, conaffinity=0)
            glove = spec.worldbody.add_body(name="glove", mocap=True, pos=PARKED)  # as sim_fakes/world.py draws it
            glove.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.045, 0, 0], rgba=GLOVE_RGBA, contype=0,
                           conaffinity=0)
            glove.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.035, 0, 0], fromto=[0, 0, 0, 0, 0, 0.6],
                           rgba=GLOVE_RGBA, contype=0, conaffinity=0)
            fw, fh = FLOOR_BOARD.size_m()
            poster = spec.worldbody.add_body(name="floor_board", mocap=True, pos=PARKED)
            # Upside down, so that its textured -z face looks up at the cameras.
            poster.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[fw / 2, fh / 2, BOARD_THICKNESS / 2],
                            quat=[0.0, 1.0, 0.0, 0.0], material="floor_board", contype=0, conaffinity=0)
            return spec

        self.world = SimWorld(draw_scenario(seed, n_agents), extend=extend)
        self.renderer = mujoco.Renderer(self.world.model, IMAGE_HEIGHT, IMAGE_WIDTH)
        self.arms = [FakeArm(self.world, i, guard, retreat_xyz) for i in range(n_agents)]
        self.grippers = [FakeGripper(self.world, arm) for arm in self.arms]
        self.cameras = [FakeRGBDCamera(self.world, self.renderer, i, seed=seed * 1000 + i) for i in range(n_agents)]
        self.world.step(1.0)  # let the ropes settle, as a run does
        m = self.world.model
        self._geoms = {
            "rope": [g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("rope")],
            "box": [m.geom("box").id],
            "indicator": [m.geom("indicator").id],
        }
        self._rgba = m.geom_rgba.copy()
        self._floor_pose = self._floor_board_pose()

    # ---- what only the simulator knows: the tests compare the wizard's results with it --------

    def true_T_base_cam(self) -> np.ndarray:
        return T_base_camera()

    def true_T_world_base(self, agent: int) -> np.ndarray:
        return self.world.T_world_base[agent].copy()

    def segmentation_truth(self, agent: int) -> dict[str, np.ndarray]:
        """Pixel masks of the rope, box and indicator as the renderer draws them."""
        m, d = self.world.model, self.world.data
        mujoco.mj_forward(m, d)
        self.renderer.enable_segmentation_rendering()
        self.renderer.update_scene(d, camera=f"cam{agent}")
        ids = self.renderer.render()[..., 0]
        self.renderer.disable_segmentation_rendering()
        return {item: np.isin(ids, geoms) for item, geoms in self._geoms.items()}

    # ---- what the stage does with it ----------------------------------------------------------

    def show(self, visible: frozenset[str]) -> None:
        m = self.world.model
        for item, geoms in self._geoms.items():
            for g in geoms:
                m.geom_rgba[g] = self._rgba[g] if item in visible else (0.0, 0.0, 0.0, 0.0)  # alpha 0: not drawn
        pose = self._floor_pose if "floor_board" in visible else np.block([[np.eye(3), PARKED[:, None]], [0, 0, 0, 1]])
        self.world.set_mocap("floor_board", pose)
        self.world.set_mocap("glove", self._glove_pose() if "glove" in visible else
                             np.block([[np.eye(3), PARKED[:, None]], [0, 0, 0, 1]]))
        mujoco.mj_forward(m, self.world.data)

    def _glove_pose(self) -> np.ndarray:
        """A hand held still beside the box, on the agents' side of it."""
        box = np.array(self.world.scenario.box_xy, dtype=float)
        agents = np.mean([[a.x, a.y] for a in self.world.scenario.agents], axis=0)
        towards = (agents - box) / max(float(np.linalg.norm(agents - box)), 1e-9)
        T = np.eye(4)
        T[:3, 3] = [*(box + GLOVE_HELD[0] * towards), GLOVE_HELD[1]]
        return T

    def _floor_board_pose(self) -> np.ndarray:
        """Where a person would lay the poster: wholly in every camera's view, as near to the
        farthest camera as that allows (a grid search over the floor, using the simulator's truth)."""
        scenario = self.world.scenario
        K = camera_intrinsics()
        cams = [np.linalg.inv(T_wb @ T_base_camera()) for T_wb in self.world.T_world_base]
        fw, fh = FLOOR_BOARD.size_m()
        corners = np.array([[sx * fw / 2, sy * fh / 2, 0.0, 1.0] for sx in (-1, 1) for sy in (-1, 1)])
        yaw = float(np.mean([a.yaw for a in scenario.agents])) + np.pi / 2  # long side across the views
        box = np.array(scenario.box_xy)
        best, best_cost = None, np.inf
        for dx in np.arange(-3.0, 3.01, 0.1):
            for dy in np.arange(-3.0, 3.01, 0.1):
                T = np.eye(4)
                c, s = np.cos(yaw), np.sin(yaw)
                T[:2, :2] = [[c, -s], [s, c]]
                T[:3, 3] = [box[0] + dx, box[1] + dy, BOARD_THICKNESS / 2 + 0.001]
                cost = 0.0
                for T_cam_world in cams:
                    p = (T_cam_world @ T @ corners.T)[:3]
                    if np.any(p[2] < 0.3):
                        cost = np.inf
                        break
                    u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
                    if np.any((u < 40) | (u > K.width - 40) | (v < 40) | (v > K.height - 40)):
                        cost = np.inf
                        break
                    cost = max(cost, float(np.linalg.norm((T_cam_world @ T)[:3, 3])))
                if cost < best_cost:
                    best, best_cost = T, cost
        if best is None:
            raise RuntimeError("no floor spot is in every camera's view for this scenario")
        return best

    def read(self, agent: int) -> Frame:
        return self.cameras[agent].read()

    def close(self) -> None:
        self.renderer.close()
        self._textures.cleanup()


class SimStage(Stage):
    """The fake world's stand-in for the person at the rig: it moves and hides bodies itself."""

    START_XYZ = (0.55, 0.0, 0.40)  # where the plate faces the camera, clear of the arm's own links

    def __init__(self, scene: CalibrationScene, say):
        self.scene = scene
        self.say = say

    def arrange(self, visible: frozenset[str], why: str) -> None:
        self.say(f"[sim] {why}: showing {', '.join(sorted(visible)) or 'the empty floor'}")
        self.scene.show(visible)

    def present_gripper_board(self, agent: int, arm) -> np.ndarray:
        T = tool_down_pose(self.START_XYZ)  # the plate then faces the mast camera
        self.say(f"[sim] agent{agent}: plate on the gripper, arm to its start pose {self.START_XYZ}")
        arm.move_linear(T, 0.25)
        return arm.tcp_pose()

    def clear_view(self, agent: int, arm, retreat_xyz) -> None:
        arm.move_linear(tool_down_pose(retreat_xyz), 0.25)


def open_calibration_devices(n_agents: int, seed: int, settings, say) -> CalibrationDevices:
    """The calibration wizard's devices in the fake world: its arms, cameras and a stage that places things."""
    guard = MotionGuard.from_settings(settings)
    scene = CalibrationScene(n_agents, seed, guard, settings.retreat_xyz)
    agents = [AgentDevices(f"agent{i}", scene.arms[i], scene.cameras[i], f"fake-cam{i}", "fake")
              for i in range(n_agents)]
    return CalibrationDevices(agents, SimStage(scene, say), tcp_offset_transform(TCP_OFFSET), settle=lambda: None,
                              on_close=[scene.close], scene=scene)
