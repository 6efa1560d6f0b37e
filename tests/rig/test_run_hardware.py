"""`deri run --robot ur5e` end to end: the real ur-rtde client and the Robotiq client against the loopback
controller emulator (a child process on a free loopback address), the MuJoCo world following the arm
and the simulated camera looking at it (--camera fake); faults injected mid-step; the rig config file.

Each run is a `deri` subprocess, as a user starts it; the test watches the emulated arm's state to
inject a fault at the right moment.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.core.errors import UserError
from app.rig.config import load_rig_config
from sim_fakes.ur_controller_process import EmulatorProcess

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]
UNREACHABLE = "127.0.0.247"  # nothing listens here (other test files use 127.0.0.250-252)


def start_deri(*args, stdin_text: str | None = None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    read_end, write_end = os.pipe()
    os.write(write_end, (stdin_text or "").encode())
    os.close(write_end)  # after the given answers, the end of input: nobody at the terminal
    try:
        return subprocess.Popen(DERI + [str(a) for a in args], stdin=read_end, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, env=env, preexec_fn=_default_signals)
    finally:
        os.close(read_end)


def _default_signals() -> None:
    """As from a terminal: a test runner's child may inherit ignored signals (a background job's SIGINT)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def finish(proc: subprocess.Popen, timeout: float = 120) -> tuple[int, str, str]:
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def error_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.strip()]


def events(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


def wait_for(robot: EmulatorProcess, condition, proc: subprocess.Popen, timeout: float = 60) -> dict:
    """Poll the emulated arm until condition(state) holds; fails if deri exits first."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        state = robot.state()
        if condition(state):
            return state
        if proc.poll() is not None:
            pytest.fail(f"deri ended before the moment to inject the fault: {proc.stderr.read()}")
        time.sleep(0.01)
    pytest.fail("the moment to inject the fault never came")


def pulling(state: dict) -> bool:
    """Fingers closed on the rope (stopped short of fully closed) and the arm moving: a pull."""
    return state["moving"] and state["gripper_position"] is not None and 100 < state["gripper_position"] < 250


def rig_toml(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "rig.toml"
    path.write_text(body)
    return path


@pytest.fixture
def robot():
    with EmulatorProcess(robotiq=True) as emu:  # a free loopback address, UR's 5 s unlock delay
        yield emu


def test_an_episode_with_the_real_clients_on_the_emulator_under_the_simulated_camera(robot, tmp_path):
    proc = start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--max-steps", 4, "--out", tmp_path)
    code, out, err = finish(proc)
    assert code == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    [episode] = summary["episodes"]
    assert episode["seed"] == 5 and episode["steps"] >= 1
    steps = [e for e in events(tmp_path) if e["type"] == "step"]
    assert len(steps) == episode["steps"]
    assert any(s["grasped"] for s in steps), "the world never saw a rope between the fingers"
    moved = [np.linalg.norm(np.subtract(s["box_after"], s["box_before"])) for s in steps if s["grasped"]]
    assert max(moved) > 0.05  # the pulls, made by the emulated arm, moved the simulated box
    state = robot.state()
    assert state["last_move"] is not None and not state["moving"]
    assert state["commands"][-1] == 255  # the control script was stopped when the rig closed
    assert state["gripper_position"] == 0  # and the gripper left open


def test_a_protective_stop_mid_pull_is_logged_and_the_step_retried_after_the_operators_yes(robot, tmp_path):
    config = rig_toml(tmp_path, f'robot = "ur5e"\ncamera = "fake"\n[settings]\nmax_steps = 1\n'
                                f'max_speed = 1.0\npull_speed = 0.3\nsettle_time = 0.2\n'  # a shorter test
                                f'[[agents]]\nhost = "{robot.host}"\n')
    proc = start_deri("run", "--config", config, "--seed", 5, "--out", tmp_path / "run", stdin_text="y\n")
    wait_for(robot, pulling, proc)
    robot.protective_stop()
    code, out, err = finish(proc)
    assert code == 0, err
    log = events(tmp_path / "run")
    kinds = [e["type"] for e in log]
    assert kinds.index("protective_stop") < kinds.index("protective_stop_cleared") < kinds.index("step")
    stop, cleared = log[kinds.index("protective_stop")], log[kinds.index("protective_stop_cleared")]
    assert "protective stop" in stop["message"]
    assert cleared["time"] - stop["time"] >= 5.0  # UR's rule: never unlocked sooner than 5 s after
    [step] = [e for e in log if e["type"] == "step"]
    assert step["step"] == 1 and step["protective_stops"] == 1
    assert "unlock protective stop" in robot.state()["dashboard_log"]
    assert "Unlock the protective stop" in out  # the operator was asked


def test_without_an_operators_yes_a_protective_stop_is_never_unlocked_and_the_run_ends(robot, tmp_path):
    proc = start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--out", tmp_path)  # stdin closed: nobody there to confirm
    wait_for(robot, lambda s: s["moving"], proc)
    robot.protective_stop()
    code, out, err = finish(proc)
    assert code != 0
    [line] = error_lines(err)
    assert "protective stop" in line and "not cleared" in line
    kinds = [e["type"] for e in events(tmp_path)]
    assert "protective_stop" in kinds and "protective_stop_kept" in kinds
    assert "unlock protective stop" not in robot.state()["dashboard_log"]


def test_an_emergency_stop_ends_the_run_with_one_line_and_keeps_the_log(robot, tmp_path):
    proc = start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--out", tmp_path)
    wait_for(robot, pulling, proc)
    robot.emergency_stop()
    code, out, err = finish(proc)
    assert code != 0
    [line] = error_lines(err)
    assert line.startswith("deri: error:") and "emergency stop" in line and robot.host in line
    [fault] = [e for e in events(tmp_path) if e["type"] == "arm_fault"]
    assert fault["error"] == "EmergencyStop" and fault["step"] == 1
    assert not robot.state()["moving"]


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP, signal.SIGINT])
def test_a_signal_mid_pull_stops_the_arm_and_its_script_and_keeps_the_log(robot, tmp_path, sig):
    """A closing terminal, `timeout`, systemd or Ctrl-C: the same way out. The safety requirement is the
    arm at rest within 0.5 s of the signal, so that bound is checked here."""
    proc = start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--episodes", 3, "--out", tmp_path)

    def second_pull(state: dict) -> bool:  # a step is logged already: it must survive the way out
        log = tmp_path / "events.jsonl"
        return pulling(state) and log.exists() and '"type": "step"' in log.read_text()

    wait_for(robot, second_pull, proc, timeout=120)
    logged = (tmp_path / "events.jsonl").read_text()
    sent = time.monotonic()
    proc.send_signal(sig)
    while robot.state()["moving"] and time.monotonic() - sent < 10:
        time.sleep(0.005)
    code, out, err = finish(proc)
    # The emulator's own record times the stop (CLOCK_MONOTONIC, shared with this process), so the
    # polling above adds nothing to it; the client's stop, not the script's watchdog, must end it.
    state = robot.state()
    last = state["motions"][-1]
    assert last["stop_commanded"] is not None and not state["watchdog_trips"]
    assert last["end"] - sent < 0.5
    assert code == 128 + sig
    [line] = error_lines(err)
    assert f"interrupted by {signal.Signals(sig).name}" in line and "arms stopped" in line
    assert not state["moving"] and state["commands"][-1] == 255  # stopped, and the control script stopped
    assert (tmp_path / "events.jsonl").read_text().startswith(logged)  # what was logged is kept


def test_a_client_killed_without_a_word_leaves_the_arm_at_rest_within_the_script_watchdog(robot, tmp_path):
    """kill -9 (or a crash, or a pulled cable): no `finally` runs, so the controller's side must stop
    the arm. The UR5e adapter sets the control script's watchdog and kicks it while it lives."""
    proc = start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--episodes", 3, "--out", tmp_path)
    wait_for(robot, pulling, proc)
    period = robot.state()["watchdog_period"]
    assert period == pytest.approx(0.5)  # UR5eConfig.script_watchdog_hz
    killed = time.monotonic()  # CLOCK_MONOTONIC: the emulator's process reads the same clock
    proc.kill()
    finish(proc)
    while robot.state()["moving"] and time.monotonic() - killed < 10:
        time.sleep(0.005)
    state = robot.state()
    [tripped] = state["watchdog_trips"]
    assert not state["moving"] and state["runtime_state"] == 1  # the program stopped, the arm at rest
    assert tripped - killed < period + 0.1  # its period after the last kick, and the 500 Hz loop's step


def test_a_lost_connection_ends_the_run_with_a_clear_last_line_and_keeps_the_log(robot, tmp_path):
    proc = start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--out", tmp_path)
    wait_for(robot, pulling, proc)
    robot.drop_connection()
    code, out, err = finish(proc)
    assert code != 0 and "Traceback" not in err
    # ur-rtde's own threads print their reconnect attempts: into hardware.log, so deri's verdict is the one line.
    assert len(error_lines(err)) == 1, err
    [line] = error_lines(err)
    assert line.startswith("deri: error:") and "lost the connection" in line and robot.host in line
    assert "RTDE" not in out
    assert "RTDEControlInterface" in (tmp_path / "hardware.log").read_text()
    [fault] = [e for e in events(tmp_path) if e["type"] == "arm_fault"]
    assert fault["error"] == "ConnectionLost"


@pytest.mark.parametrize("body, key", [
    ('robot = "ur5e"\n[[agents]]\nhots = "127.0.0.2"\n', "agents[0].hots"),
    ('robot = "ur5e"\n[settings]\nmax_sped = 0.2\n[[agents]]\nhost = "127.0.0.2"\n', "settings.max_sped"),
    ('robot = "ur5e"\n[settings.workspace]\nbox_max = [0.8, 0.8]\n[[agents]]\nhost = "127.0.0.2"\n',
     "settings.workspace.box_max"),
    ('robot = "ur5e"\n[[agents]]\nhost = "127.0.0.2"\n[agents.limits]\nmax_speed = "fast"\n',
     "agents[0].limits.max_speed"),
    ('robot = "ur5e"\n[[agents]]\nhost = "127.0.0.2"\nrope_length_m = -3.0\n', "agents[0].rope_length_m"),
    ('camera = "d435"\n[[agents]]\nhost = "127.0.0.2"\n', "camera"),
    ('robot = "ur5e"\n[[agents]]\nhost = "127.0.0.2"\n[[agents]]\nhost = "127.0.0.2"\n', "agents[1].host"),
    ('robot = "ur5e"\nhost 127.0.0.2\n', "line 2"),  # not TOML: tomllib's line and column
])
def test_a_bad_rig_config_names_the_file_and_the_key(tmp_path, body, key):
    path = rig_toml(tmp_path, body)
    with pytest.raises(UserError) as caught:
        load_rig_config(path)
    message = str(caught.value)
    assert str(path) in message and key in message and "\n" not in message


def test_a_bad_rig_config_key_on_the_command_line_is_one_line(tmp_path):
    path = rig_toml(tmp_path, 'robot = "ur5e"\ncamera = "fake"\n[[agents]]\nhost = "127.0.0.2"\nserial = "1"\n')
    code, out, err = finish(start_deri("run", "--config", path, "--out", tmp_path / "run"))
    assert code == 1
    [line] = error_lines(err)
    assert "agents[0].serial" in line and "rig.toml" in line and "camera_serial" in line


def test_real_cameras_need_the_target_and_every_agents_calibration(tmp_path):
    from app.rig.config import hardware_request

    no_target = rig_toml(tmp_path, 'camera = "d455"\n[[agents]]\nhost = "127.0.0.2"\ncalibration = "a.json"\n')
    with pytest.raises(UserError, match="target_xy"):
        hardware_request(load_rig_config(no_target), "ur5e", None, [], [], None, None)
    no_file = rig_toml(tmp_path, 'camera = "d455"\ntarget_xy = [1, 0]\n[[agents]]\nhost = "127.0.0.2"\n')
    with pytest.raises(UserError, match="calibration for agent agent0"):
        hardware_request(load_rig_config(no_file), "ur5e", None, [], [], None, None)


def test_the_simulated_camera_refuses_a_real_controller(tmp_path):
    code, out, err = finish(start_deri("run", "--robot", "ur5e", "--host", "192.168.1.10", "--camera", "fake",
                                       "--out", tmp_path), timeout=30)
    assert code == 1
    [line] = error_lines(err)
    assert "192.168.1.10" in line and "loopback" in line


def test_the_example_rig_config_loads_with_its_limits():
    config = load_rig_config(Path(__file__).parents[2] / "configs" / "rig.example.toml")
    assert config.robot == "ur5e" and len(config.agents) == 2
    assert config.agents[0].max_speed is not None and config.agents[0].workspace is not None
    assert config.agents[0].calibration.endswith(".json") and config.target_xy is not None
    assert [a.rope_length_m for a in config.agents] == [3.0, 3.5]


def test_an_unreachable_host_is_one_line_naming_it():
    code, out, err = finish(start_deri("run", "--robot", "ur5e", "--host", UNREACHABLE, "--camera", "fake"),
                            timeout=30)
    assert code == 1
    [line] = error_lines(err)
    assert UNREACHABLE in line and "Traceback" not in err


def calibration_file(path: Path, serial: str) -> Path:
    """A complete calibration file in `deri calibrate`'s format, for camera `serial`."""
    from app.perception.segmentation import ColourThresholds
    from app.core.workspace import Workspace
    from calibration import files
    from sim_fakes.world import T_base_camera

    record = files.empty_record(path.stem, UNREACHABLE)
    record.update(
        camera={"intrinsics": dict(width=848, height=480, fx=430.0, fy=430.0, cx=423.5, cy=239.5),
                "depth_scale_m": 0.001, "serial": serial},
        T_base_cam=files.matrix_to_json(T_base_camera()), handeye={"residual_mm": 1.0, "residual_deg": 0.1, "n_poses": 12},
        ground_plane=[0.0, 0.0, 1.0, 0.0], ground={"rms_mm": 1.0},
        colour_thresholds=files.thresholds_to_json(ColourThresholds()),
        workspace=files.workspace_to_json(Workspace(), 0.08), T_world_base=files.matrix_to_json(np.eye(4)),
        world={"method": "written by the test"})
    files.write_record(path, record)
    return path


def d455_config(tmp_path: Path, agent_lines: str) -> Path:
    return rig_toml(tmp_path, f'robot = "ur5e"\ncamera = "d455"\ntarget_xy = [0.5, 0.0]\n[[agents]]\n'
                              f'host = "{UNREACHABLE}"\ncalibration = "left.json"\n{agent_lines}')


def test_the_calibrated_camera_not_connected_is_one_line_saying_what_is(tmp_path):
    calibration_file(tmp_path / "left.json", "000000000001")
    code, out, err = finish(start_deri("run", "--config", d455_config(tmp_path, ""), "--out", tmp_path / "run"),
                            timeout=30)
    assert code == 1
    [line] = error_lines(err)
    assert "000000000001" in line and "connected" in line  # the cameras present (none, on this machine)


def test_a_camera_other_than_the_calibrated_one_is_refused_before_anything_opens(tmp_path):
    from app.rig.devices import open_episode
    from app.rig.config import hardware_request

    calibration_file(tmp_path / "left.json", "000000000001")
    config = load_rig_config(d455_config(tmp_path, 'camera_serial = "000000000002"\n'))
    request, settings = hardware_request(config, None, None, [], [], None, None)
    with pytest.raises(UserError, match="camera 000000000002 is asked for, but .*left.json was made with camera "
                                        "000000000001"):
        open_episode(request, settings, 0)


def test_a_d455_rig_replays_the_calibrated_cameras_recording_beside_the_emulated_arm(robot, tmp_path):
    from app.hardware.d455.camera import D455Camera
    from app.hardware.d455.recording import synthetic_frames, write_recording
    from app.hardware.robotiq import RobotiqGripper
    from app.hardware.ur5e.arm import UR5eArm
    from app.rig.devices import open_episode
    from app.rig.config import hardware_request

    write_recording(tmp_path / "left.db3", synthetic_frames(40), serial="000000000001", pace=False)
    calibration_file(tmp_path / "left.json", "000000000001")
    config = load_rig_config(d455_config(tmp_path, 'replay = "left.db3"\n'))
    request, settings = hardware_request(config, None, None, [robot.host], [], None, None)
    rig = open_episode(request, settings, 0)
    try:
        [agent] = rig.agents
        assert isinstance(agent.arm, UR5eArm) and isinstance(agent.gripper, RobotiqGripper)
        assert isinstance(agent.camera, D455Camera) and agent.camera.serial == "000000000001"
        frame = agent.camera.read()
        assert frame.intrinsics.fx == pytest.approx(50.0) and frame.depth_m.shape == (48, 64)
        assert np.allclose(rig.target_world, [0.5, 0.0])
    finally:
        rig.close()
    assert robot.state()["commands"][-1] == 255  # closing the rig stopped the arm's script

