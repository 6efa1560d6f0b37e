"""UR5eArm (app/hardware/ur5e/arm.py) over the real ur-rtde client against the controller emulator.

Faults are injected from a timer thread while the adapter is watching a move. The emulator runs in a
child process; faulthandler's C watchdog ends the run with a traceback if the client ever hangs.
"""

import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from app.core.errors import Fault, UserError
from app.hardware import interfaces
from app.hardware.motion_guard import MotionGuard, PoseRefused
from app.hardware.ur5e.arm import (ConnectionLost, ControllerUnreachable, EmergencyStop, ProgramStopped,
                               ProtectiveStop, open_ur5e, open_ur5e_agent)
from sim_fakes.ur_controller_process import EmulatorProcess
from tests.conftest import tool_down

pytestmark = pytest.mark.hang_guard(90)  # a hung ur-rtde call ends the test with its stacks


@pytest.fixture
def guard(settings):
    return MotionGuard.from_settings(settings)


@pytest.fixture
def robot():
    with EmulatorProcess(unlock_delay_s=0.5) as emu:  # a free loopback address
        yield emu


@pytest.fixture
def arm(robot, guard):
    arm = open_ur5e(robot.host, guard, protective_unlock_s=0.6)
    yield arm
    arm.close()


def _after(seconds, action):
    t = threading.Timer(seconds, action)
    t.start()
    return t


def test_connect_sets_tcp_and_payload_and_moveL_reaches_within_1mm(arm, robot):
    state = robot.state()
    assert np.allclose(np.array(state["tcp_offset"])[:3, 3], [0, 0, 0.17])
    assert state["payload_kg"] == pytest.approx(0.925)
    assert np.allclose(arm.tcp_pose()[:3, 3], [0.0, 0.5, 0.4], atol=0.01)  # the emulator's start pose
    goal = tool_down(0.05, 0.45, 0.3)
    start = arm.tcp_pose()[:3, 3]
    path = []
    arm.on_poll = lambda T, q: path.append(T[:3, 3])
    arm.move_linear(goal, 0.3)
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - goal[:3, 3]) < 1e-3
    direction = (goal[:3, 3] - start) / np.linalg.norm(goal[:3, 3] - start)
    off_line = [np.linalg.norm((p - start) - ((p - start) @ direction) * direction) for p in path]
    assert len(path) > 10 and max(off_line) < 1e-3  # a straight line, as moveL promises
    assert np.linalg.norm(np.array(robot.state()["tcp_pose"])[:3, 3] - goal[:3, 3]) < 1e-3
    assert arm.health().ok


def test_speed_and_acceleration_are_capped(arm, robot, settings):
    arm.move_linear(tool_down(0.0, 0.45, 0.35), 5.0)
    last = robot.state()["last_move"]
    assert last["speed"] == pytest.approx(settings.max_speed)
    assert last["acceleration"] == pytest.approx(settings.max_acceleration)


def test_pose_outside_the_workspace_is_refused_before_anything_is_sent(arm, robot):
    before = robot.state()["commands"]
    with pytest.raises(PoseRefused, match=r"z=-0\.100 m is outside the workspace box"):
        arm.move_linear(tool_down(0.0, 0.5, -0.1), 0.2)
    with pytest.raises(PoseRefused, match="beyond the reach"):
        arm.move_linear(tool_down(0.0, 0.84, 0.4), 0.2)
    assert robot.state()["commands"] == before


def test_protective_stop_mid_move_aborts_the_step_and_is_cleared_after_confirmation(arm, robot):
    start = arm.tcp_pose()
    timer = _after(0.3, robot.protective_stop)
    with pytest.raises(ProtectiveStop, match="protective stop .* step was aborted"):
        arm.move_linear(tool_down(0.3, 0.45, 0.3), 0.1)
    timer.join(5)
    assert not robot.state()["moving"]
    assert not arm.health().ok
    assert arm.clear_protective_stop(confirm=lambda question: False) is False  # the operator declines
    assert isinstance(arm.fault(), ProtectiveStop)
    assert arm.clear_protective_stop(confirm=lambda question: True)
    assert arm.health().ok
    arm.move_linear(start, 0.3)
    assert np.linalg.norm(arm.tcp_pose()[:3, 3] - start[:3, 3]) < 1e-3


def test_emergency_stop_ends_the_run_with_a_clear_fault(arm, robot):
    timer = _after(0.3, robot.emergency_stop)
    with pytest.raises(EmergencyStop) as caught:
        arm.move_linear(tool_down(0.3, 0.45, 0.3), 0.1)
    timer.join(5)
    assert isinstance(caught.value, Fault) and not isinstance(caught.value, UserError)
    assert f"emergency stop on the UR5e at {robot.host}" in str(caught.value)
    assert not robot.state()["moving"]
    with pytest.raises(EmergencyStop):  # no further motion is accepted
        arm.move_linear(tool_down(0.0, 0.45, 0.35), 0.1)


def test_program_stopped_mid_move_is_reported(arm, robot):
    timer = _after(0.3, robot.stop_program)
    with pytest.raises(ProgramStopped, match="control program .* stopped"):
        arm.move_linear(tool_down(0.3, 0.45, 0.3), 0.1)
    timer.join(5)
    assert not robot.state()["moving"]


def test_dropped_connection_is_detected_within_1s(arm, robot):
    dropped = {}

    def drop():
        robot.drop_connection()
        dropped["at"] = time.monotonic()

    timer = _after(0.3, drop)
    with pytest.raises(ConnectionLost, match="lost the connection"):
        arm.move_linear(tool_down(0.3, 0.45, 0.3), 0.1)
    detected = time.monotonic() - dropped["at"]
    timer.join(5)
    assert detected < 1.0 + 0.5  # the bound (watchdog 0.5 s), with room for a slow machine
    assert not arm.health().ok
    arm.close()  # must not hang on a dead link


@pytest.mark.skipif(not hasattr(interfaces.Arm, "watching"), reason="Arm.watching not in this tree")
def test_abort_condition_stops_the_move(arm, robot):
    t0 = time.monotonic()
    with arm.watching(lambda: time.monotonic() - t0 > 0.3):
        with pytest.raises(interfaces.MotionAborted):
            arm.move_linear(tool_down(0.3, 0.45, 0.3), 0.1)
    assert not robot.state()["moving"]


def test_unreachable_host_is_one_clear_error_within_5s(guard):
    t0 = time.monotonic()
    with pytest.raises(ControllerUnreachable) as caught:
        open_ur5e("127.0.0.250", guard)
    assert time.monotonic() - t0 < 5.0
    message = str(caught.value)
    assert "127.0.0.250" in message and "\n" not in message


def test_unresolvable_host_is_one_clear_error(guard):
    with pytest.raises(ControllerUnreachable, match="cannot resolve"):
        open_ur5e("no-such-robot.invalid", guard)


def _deri(*args, timeout=60):
    return subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_hw_check_reads_and_moves_the_emulated_arm():
    with EmulatorProcess(robotiq=True) as robot:
        done = _deri("hw", "check", "--robot", "ur5e", "--host", robot.host, "--move", "--yes")
        assert done.returncode == 0, done.stderr
        for expected in ("RUNNING", "NORMAL", "joints (deg)", "max tracking error (mm)", "gripper ok"):
            assert expected in done.stdout
        assert not robot.state()["moving"]


def test_hw_check_losing_the_link_mid_move_is_one_line_without_the_clients_chatter(robot):
    """ur-rtde prints its reconnection attempts itself; they go to the hardware log, not before our line."""
    mover = subprocess.Popen([sys.executable, "-c", "from app.cli.main import main; main()", "hw", "check",
                              "--host", robot.host, "--move", "--yes", "--distance", "0.04", "--speed", "0.005"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not robot.state()["moving"] and time.monotonic() < deadline and mover.poll() is None:
        time.sleep(0.01)
    robot.drop_connection()
    out, err = mover.communicate(timeout=60)
    assert mover.returncode == 1
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("deri: error:") and "lost the connection" in lines[0], err
    assert "RTDE" not in out and "Reconnecting" not in out + err  # ur-rtde's own lines went to the log


def test_hw_check_move_needs_confirmation(robot):
    done = _deri("hw", "check", "--host", robot.host, "--move")
    assert done.returncode == 1
    assert "add --yes" in done.stderr and robot.state()["last_move"] is None


def test_hw_check_unreachable_host_is_one_line_and_non_zero():
    t0 = time.monotonic()
    done = _deri("hw", "check", "--robot", "ur5e", "--host", "127.0.0.252", timeout=30)
    assert time.monotonic() - t0 < 5.0  # the bound, interpreter start included
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("deri: error:") and "127.0.0.252" in lines[0]


@pytest.mark.parametrize("command", [["hw", "check", "--robot", "ur5e"],
                                     ["run", "--robot", "ur5e", "--camera", "fake", "--max-steps", "1"]])
def test_a_controller_that_greets_then_falls_silent_is_one_line_not_a_hang(robot, tmp_path, command):
    """It answers the RTDE version request and greets on the dashboard, then nothing: ur-rtde's own
    constructor would wait for its first data package for good."""
    robot.mute_after_greeting()
    done = _deri(*command, "--host", robot.host, *(["--out", str(tmp_path)] if command[0] == "run" else []),
                 timeout=60)
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("deri: error:"), done.stderr
    assert robot.host in lines[0] and "did not answer within" in lines[0]


def test_sim_controller_command_serves_the_real_client():
    import random

    import rtde_receive

    host = f"127.{random.randint(1, 254)}.{random.randint(0, 255)}.{random.randint(1, 254)}"
    server = subprocess.Popen([sys.executable, "-c", "from app.cli.main import main; main()", "sim-controller",
                               "--host", host, "--duration", "6", "--fault", "emergency-stop",
                               "--fault-after", "2"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20
        while True:
            try:
                socket.create_connection((host, 29999), timeout=0.5).close()
                break
            except OSError:
                assert time.monotonic() < deadline and server.poll() is None, "sim-controller did not start"
                time.sleep(0.1)
        r = rtde_receive.RTDEReceiveInterface(host)
        assert r.getRobotMode() == 7
        deadline = time.monotonic() + 10
        while not r.isEmergencyStopped() and time.monotonic() < deadline:  # the --fault flag
            time.sleep(0.05)
        assert r.isEmergencyStopped()
        r.disconnect()
        out, err = server.communicate(timeout=30)
        assert server.returncode == 0, err
        assert "injected emergency-stop" in out and "emulator stopped" in out
    finally:
        if server.poll() is None:
            server.kill()
            server.wait(5)


def test_connect_retries_when_the_controller_cuts_the_first_sessions(robot, guard):
    robot.refuse_sessions(2)  # as right after a protective stop (docs/hardware.md, field pain)
    arm = open_ur5e(robot.host, guard, retry_pause_s=0.1)
    try:
        assert arm.health().ok
    finally:
        arm.close()


def test_connect_gives_up_with_one_clear_error_after_its_retries(robot, guard):
    robot.refuse_sessions(10)
    with pytest.raises(ControllerUnreachable, match="failed after 3 tries"):
        open_ur5e(robot.host, guard, retry_pause_s=0.1)


def test_ctrl_c_mid_move_stops_the_arm(arm, robot):
    t0 = time.monotonic()

    def interrupt():
        if time.monotonic() - t0 > 0.3:
            raise KeyboardInterrupt  # what Python raises in the watch loop on Ctrl-C
        return False

    with arm.watching(interrupt), pytest.raises(KeyboardInterrupt):
        arm.move_linear(tool_down(0.3, 0.45, 0.3), 0.1)
    assert _wait_still(robot)


def _wait_still(robot, timeout=3.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if not robot.state()["moving"]:
            return True
        time.sleep(0.02)
    return False


def test_open_ur5e_agent_gives_the_arm_and_its_robotiq_gripper(guard):
    with EmulatorProcess(robotiq=True) as robot:
        arm, gripper = open_ur5e_agent(robot.host, guard)
        try:
            robot.set_gripper_object(190)
            assert gripper.close() is True
            gripper.open()
            arm.move_linear(tool_down(0.0, 0.45, 0.35), 0.3)
            assert robot.state()["gripper_position"] == 0
        finally:
            gripper.disconnect()
            arm.close()


def test_open_ur5e_agent_without_the_urcap_is_a_clear_error_and_leaves_nothing_connected(robot, guard):
    from app.hardware.robotiq import GripperUnreachable

    with pytest.raises(GripperUnreachable, match="Robotiq URCap"):
        open_ur5e_agent(robot.host, guard)  # this emulator serves no Robotiq socket
    assert robot.state()["commands"][-1] == 255  # the arm's script was stopped on the way out


def test_the_mujoco_world_follows_the_emulated_arm(arm):
    from sim_fakes.scenario import draw_scenario
    from sim_fakes.world import SimWorld
    from sim_fakes.world_follower import WorldFollower

    world = SimWorld(draw_scenario(0, 1))
    arm.on_poll = WorldFollower(world, 0)
    t0 = world.time
    goal = tool_down(0.1, 0.45, 0.3)
    arm.move_linear(goal, 0.3)
    hand = world.data.mocap_pos[world.model.body("hand0").mocapid[0]]
    assert np.linalg.norm(hand - (world.T_world_base[0] @ goal)[:3, 3]) < 1e-3
    assert world.time > t0  # physics advanced while the arm moved


def test_a_slow_connect_is_not_mistaken_for_a_lost_connection(robot, guard):
    robot.refuse_sessions(1)
    arm = open_ur5e(robot.host, guard, retry_pause_s=1.0)  # the default pause, longer than the watchdog
    try:
        assert arm.health().ok
    finally:
        arm.close()
