"""From wherever a UR5e rests to the ready pose: the motion guard's joint-move check, the UR5e adapter's
moveJ over the real ur-rtde client against the loopback controller emulator, and `deri hw check --move`
started at UR's home pose (joints 0, -90, 90, -90, -90, 0 deg), where the tool is outside the default
workspace box."""

import subprocess
import sys

import numpy as np
import pytest

from app.core.settings import Settings
from app.core.ur5e import MAX_JOINT_SPEED, READY_Q_DEG, UR_HOME_Q_DEG, tool_down_pose
from app.core.workspace import Workspace
from app.hardware.motion_guard import MotionGuard, PoseRefused
from app.hardware.ur5e import kinematics as ur5e
from app.hardware.ur5e.arm import open_ur5e
from app.hardware.ur5e.pose import pose_to_matrix
from sim_fakes.ur_controller_process import EmulatorProcess

pytestmark = pytest.mark.hang_guard(120)

TCP = pose_to_matrix((0.0, 0.0, 0.17, 0.0, 0.0, 0.0))  # the adapter's default gripper TCP
HOME, READY = np.radians(UR_HOME_Q_DEG), np.radians(READY_Q_DEG)


def forward(q):
    return ur5e.forward(q, TCP)


@pytest.fixture
def guard():
    return MotionGuard(Workspace(), max_speed=0.25, max_acceleration=0.5)


def test_the_home_pose_is_outside_the_default_box_and_the_ready_pose_inside_at_the_retreat_point():
    assert "outside the workspace box" in Workspace().violation(forward(HOME)[:3, 3])
    ready = forward(READY)
    assert Workspace().violation(ready[:3, 3]) is None
    assert np.allclose(ready[:3, 3], Settings().retreat_xyz, atol=2e-3)
    assert np.allclose(ready[:3, :3], tool_down_pose((0, 0, 0))[:3, :3], atol=2e-3)  # the tool points down


def test_a_straight_move_from_home_is_refused_but_the_joint_move_to_ready_is_admitted(guard):
    with pytest.raises(PoseRefused, match="outside the workspace box"):
        guard.admit(forward(HOME), forward(READY), 0.1)
    motion = guard.admit_joint_move(HOME, READY, 1.0, forward)
    assert 0 < motion.speed <= 1.0 and 0 < motion.acceleration
    assert np.allclose(motion.T_end, forward(READY))


def test_the_joint_move_caps_the_tools_speed_along_the_path(guard):
    """The leading joint's speed is capped so that the tool, at its fastest point, keeps max_speed."""
    motion = guard.admit_joint_move(HOME, READY, MAX_JOINT_SPEED, forward)
    path = HOME + np.linspace(0, 1, 2001)[:, None] * (READY - HOME)
    tcp = np.array([forward(q)[:3, 3] for q in path])
    per_rad = np.linalg.norm(np.diff(tcp, axis=0), axis=1) / np.abs(np.diff(path, axis=0)).max(axis=1)
    assert motion.speed * per_rad.max() <= guard.max_speed * 1.02
    assert motion.speed * per_rad.max() >= guard.max_speed * 0.9  # capped by the tool, not far below it
    fast = MotionGuard(Workspace(), max_speed=1.0, max_acceleration=1.0)
    assert fast.admit_joint_move(HOME, READY, 0.2, forward).speed == pytest.approx(0.2)  # asked below the caps


def test_a_joint_move_ending_outside_the_workspace_is_refused(guard):
    with pytest.raises(PoseRefused, match="the tool would end at"):
        guard.admit_joint_move(READY, HOME, 0.5, forward)


def test_a_joint_move_whose_path_dips_below_the_floor_is_refused(guard):
    """Both ends are inside the box, but turning the shoulder forward and back on the way dips the
    tool under the floor."""
    start = ur5e.inverse(tool_down_pose((0.5, 0.1, 0.05)), READY, TCP)
    end = ur5e.inverse(tool_down_pose((0.5, -0.1, 0.05)), READY, TCP)
    detour = end.copy()
    detour[1] += 2 * np.pi  # the same pose, reached by turning the shoulder all the way round
    guard.admit_joint_move(start, end, 0.5, forward)  # the short way round stays above the floor
    with pytest.raises(PoseRefused, match="on the way the tool passes"):
        guard.admit_joint_move(start, detour, 0.5, forward)


@pytest.mark.parametrize("bad", [np.full(6, np.nan), np.zeros(5), np.full(6, 7.0)])
def test_joint_targets_that_are_no_joint_angles_are_refused(guard, bad):
    with pytest.raises(PoseRefused):
        guard.admit_joint_move(READY, bad, 0.5, forward)


def test_the_operators_approval_is_asked_after_the_checks_and_can_refuse(guard):
    from dataclasses import replace

    asked = []

    def refuse(what):
        asked.append(what)
        raise PoseRefused("the operator said no")

    asking = replace(guard, approve=refuse)
    with pytest.raises(PoseRefused, match="the tool would end at"):
        asking.admit_joint_move(READY, HOME, 0.5, forward)
    assert asked == []  # a move the guard refuses is never put to the operator
    with pytest.raises(PoseRefused, match="the operator said no"):
        asking.admit_joint_move(HOME, READY, 0.5, forward)
    assert len(asked) == 1 and asked[0].startswith("joint move to (-105.5, -90.2")


def test_the_adapter_reaches_the_ready_pose_from_home_by_moveJ():
    with EmulatorProcess(q0=HOME) as robot:
        arm = open_ur5e(robot.host, MotionGuard.from_settings(Settings()))
        try:
            arm.move_joints(READY, 0.5)
            assert np.allclose(arm.joint_positions(), READY, atol=1e-3)
        finally:
            arm.close()
        state = robot.state()
    assert 1 in state["commands"] and state["last_move"]["cmd"] == 1  # a moveJ
    assert state["last_move"]["speed"] <= 0.5


def _deri(*args, timeout=120):
    return subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_hw_check_move_works_from_urs_home_pose_and_tests_the_gripper():
    with EmulatorProcess(robotiq=True, q0=HOME) as robot:
        done = _deri("hw", "check", "--host", robot.host, "--move", "--yes")
        state = robot.state()
    assert done.returncode == 0, done.stderr
    assert "0.0 -90.0 90.0 -90.0 -90.0 0.0" in done.stdout  # it started at home
    assert "max tracking error (mm)" in done.stdout and "gripper ok" in done.stdout
    assert np.allclose(state["q"], HOME, atol=1e-3)  # up and back: where it was
    assert state["gripper_position"] == 0  # left open


def test_hw_check_move_at_the_top_of_the_reach_moves_down_and_back():
    top = np.radians([-90.0, -90.0, 36.0, -90.0, -90.0, 0.0])  # the tool 0.847 m from the shoulder, above it
    assert 0.84 < np.linalg.norm(forward(top)[:3, 3] - ur5e.SHOULDER_BASE) < 0.85
    with EmulatorProcess(q0=top) as robot:
        done = _deri("hw", "check", "--host", robot.host, "--move", "--yes", "--no-gripper")
    assert done.returncode == 0, done.stderr
    assert "down" in done.stdout and "Robotiq" not in done.stdout


def test_hw_check_without_a_gripper_says_to_add_no_gripper():
    with EmulatorProcess() as robot:  # serves no Robotiq socket
        done = _deri("hw", "check", "--host", robot.host, "--move", "--yes")
    assert done.returncode == 1
    [line] = [line for line in done.stderr.splitlines() if line.strip()]
    assert "Robotiq" in line and "\n" not in line
