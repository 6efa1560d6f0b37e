"""The operator's control of `deri run` on UR5e arms, end to end: the real ur-rtde and Robotiq clients
against the loopback controller emulator (a child process), the MuJoCo world following the arm and
the simulated camera looking at it (--camera fake), or a D455 recording replayed through pyrealsense2.

What the emulator received is read back from it: a motion command is a moveJ, moveJ_IK, moveL,
moveL_FK, speedJ, speedL, servoJ or servoL (the control script's command ids 1-4, 9-11, 24).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from app.core.ur5e import READY_Q_DEG, UR_HOME_Q_DEG
from sim_fakes.ur_controller_process import EmulatorProcess
from tests.rig.test_run_hardware import calibration_file, error_lines, events, finish, rig_toml, start_deri

pytestmark = pytest.mark.hang_guard(300)

MOTION_COMMANDS = {1, 2, 3, 4, 9, 10, 11, 24}
HOME = np.radians(UR_HOME_Q_DEG)


def motions(state: dict) -> list[int]:
    return [c for c in state["commands"] if c in MOTION_COMMANDS]


@pytest.fixture
def robot():
    with EmulatorProcess(robotiq=True) as emu:
        yield emu


@pytest.fixture
def robot_at_home():
    with EmulatorProcess(robotiq=True, q0=HOME) as emu:
        yield emu


def run_on(robot, tmp_path: Path, *flags, stdin: str = "", steps: int = 1):
    return finish(start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                             "--max-steps", steps, "--out", tmp_path, *flags, stdin_text=stdin), timeout=240)


def test_confirm_step_with_no_answer_moves_nothing_and_says_so(robot, tmp_path):
    code, out, err = run_on(robot, tmp_path, "--confirm", "step")  # stdin closed: nobody to answer
    assert code == 1
    [line] = error_lines(err)
    assert "end of input" in line and "step 1" in line and "nothing moved" in line
    assert motions(robot.state()) == [] and robot.state()["last_move"] is None
    assert robot.state()["gripper_position"] == 0  # the fingers did not move either
    # what was asked about: the plan, in the base frame and drawn over the camera image
    [plan] = [e for e in events(tmp_path) if e["type"] == "plan"]
    assert len(plan["grasp_base"]) == 3 and len(plan["pull_base"]) >= 1
    assert Path(plan["png"]).is_file() and str(plan["png"]) in out.replace("\n", "")
    assert "base frame" in out and "Execute step 1 on agent0? [y/n]" in out
    [asked] = [e for e in events(tmp_path) if e["type"] == "operator"]
    assert asked["answer"] == "end of input"


def test_plan_only_sends_no_motion_command_and_draws_each_episodes_plan(robot, tmp_path):
    code, out, err = run_on(robot, tmp_path, "--plan-only", "--episodes", 2, steps=5)
    assert code == 0, err
    state = robot.state()
    assert motions(state) == [] and state["last_move"] is None
    assert state["commands"][-1] == 255  # the control script was stopped as the rig closed
    log = events(tmp_path)
    assert [e["reason"] for e in log if e["type"] == "episode"] == ["plan-only", "plan-only"]
    plans = [e for e in log if e["type"] == "plan"]
    assert [p["episode_seed"] for p in plans] == [5, 6]
    assert sorted(p.name for p in (tmp_path / "plans").iterdir()) == [
        "episode_0005_step_01_agent0.png", "episode_0006_step_01_agent0.png"]
    assert "plan only: the arms never move" in out


def test_a_run_started_at_urs_home_pose_reaches_the_ready_pose_after_the_operators_yes(robot_at_home, tmp_path):
    code, out, err = run_on(robot_at_home, tmp_path, "--confirm", "step", stdin="y\n" * 4)
    assert code == 0, err
    log = events(tmp_path)
    [ready] = [e for e in log if e["type"] == "ready_pose"]
    assert np.allclose(ready["from_deg"], UR_HOME_Q_DEG, atol=0.1) and np.allclose(ready["to_deg"], READY_Q_DEG)
    assert "ready pose: joint move to (-105.5, -90.2, 78.1, -77.9, -90.0, -15.5) deg" in out
    [step] = [e for e in log if e["type"] == "step"]
    assert step["refused"] is None
    state = robot_at_home.state()
    assert motions(state)[0] == 1  # a moveJ first, then the step's moveLs
    assert set(motions(state)[1:]) == {3}
    kinds = [e["type"] for e in log]
    assert kinds.index("ready_pose") < kinds.index("plan") < kinds.index("step")


def test_a_run_at_home_without_confirmations_reaches_the_ready_pose_by_itself(robot_at_home, tmp_path):
    """--confirm off, the default against emulated controllers: the same joint move, nothing asked."""
    code, out, err = run_on(robot_at_home, tmp_path)
    assert code == 0, err
    assert [e["type"] for e in events(tmp_path)].count("ready_pose") == 1
    assert "[y/n]" not in out


def test_no_at_the_ready_pose_question_moves_nothing(robot_at_home, tmp_path):
    code, out, err = run_on(robot_at_home, tmp_path, "--confirm", "step", stdin="n\n")
    assert code == 1
    [line] = error_lines(err)
    assert "ready pose was not confirmed" in line and "nothing moved" in line
    assert motions(robot_at_home.state()) == []


def test_an_answer_other_than_y_or_n_repeats_the_question_and_no_ends_the_episode(robot, tmp_path):
    code, out, err = run_on(robot, tmp_path, "--confirm", "step", stdin="maybe\n\nn\n")
    assert code == 0, err
    assert out.count("Execute step 1 on agent0? [y/n]") == 3
    assert "answer y or n (not 'maybe')" in out and "answer y or n (not '')" in out
    [episode] = [e for e in events(tmp_path) if e["type"] == "episode"]
    assert episode["reason"] == "operator-declined" and episode["steps"] == 0
    assert motions(robot.state()) == []


def test_confirm_motion_asks_before_every_motion_and_the_status_line_follows_the_phases(robot, tmp_path):
    code, out, err = run_on(robot, tmp_path, "--confirm", "motion", stdin="y\n" * 40)
    assert code == 0, err
    asked = [e for e in events(tmp_path) if e["type"] == "operator"]
    moves = motions(robot.state())
    assert len(asked) == len(moves) >= 3  # one yes per motion the emulator then received
    assert "agent0, step 1, approach: straight move of the tool to" in out
    assert "agent0, step 1, descend: straight move" in out
    for phase in ("approach", "descend", "close", "pull 0%", "pull 100%", "release", "retreat"):
        assert f"step 1, agent0: {phase}" in out, phase
    assert "Execute step 1" not in out  # motion replaces the step's question


def test_no_in_the_middle_of_a_step_stops_there_and_lets_go_of_the_rope(robot, tmp_path):
    """y to the approach, the descent and the pull, n to the retreat: the step ends there."""
    code, out, err = run_on(robot, tmp_path, "--confirm", "motion", stdin="y\ny\ny\nn\n")
    assert code == 0, err
    log = events(tmp_path)
    [declined] = [e for e in log if e["type"] == "operator_declined"]
    assert declined["step"] == 1
    assert [e["reason"] for e in log if e["type"] == "episode"] == ["operator-declined"]
    assert len(motions(robot.state())) == 3
    assert robot.state()["gripper_position"] == 0


def test_the_fake_world_has_no_operator_flags(tmp_path):
    code, out, err = finish(start_deri("run", "--fake", "--confirm", "step", "--out", tmp_path), timeout=120)
    assert code == 1
    [line] = error_lines(err)
    assert "--confirm and --plan-only" in line and "UR5e" in line


def d455_replay_config(tmp_path: Path, host: str, extra: str = "") -> Path:
    from app.hardware.d455.recording import synthetic_frames, write_recording

    write_recording(tmp_path / "left.db3", synthetic_frames(40), serial="000000000001", pace=False)
    calibration_file(tmp_path / "left.json", "000000000001")
    return rig_toml(tmp_path, f'robot = "ur5e"\ncamera = "d455"\ntarget_xy = [0.5, 0.0]\n{extra}[[agents]]\n'
                              f'host = "{host}"\ncalibration = "left.json"\nreplay = "left.db3"\n')


def test_between_episodes_on_real_cameras_the_operator_resets_the_scene_and_presses_enter(robot, tmp_path):
    config = d455_replay_config(tmp_path, robot.host)
    code, out, err = finish(start_deri("run", "--config", config, "--episodes", 2, "--plan-only",
                                       "--out", tmp_path / "run", stdin_text="\n"), timeout=240)
    assert code == 0, err
    assert "episode 1 of 2 done: reset the scene (box and ropes), then press Enter" in out
    assert len([e for e in events(tmp_path / "run") if e["type"] == "episode"]) == 2


def test_the_end_of_input_at_the_reset_pause_ends_the_run_after_the_finished_episode(robot, tmp_path):
    config = d455_replay_config(tmp_path, robot.host)
    code, out, err = finish(start_deri("run", "--config", config, "--episodes", 2, "--plan-only",
                                       "--out", tmp_path / "run"), timeout=240)
    assert code == 1
    [line] = error_lines(err)
    assert "end of input" in line and "after 1 episode(s)" in line
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert len(summary["episodes"]) == 1


def test_no_reset_pause_skips_it(robot, tmp_path):
    config = d455_replay_config(tmp_path, robot.host)
    code, out, err = finish(start_deri("run", "--config", config, "--episodes", 2, "--plan-only",
                                       "--no-reset-pause", "--out", tmp_path / "run"), timeout=240)
    assert code == 0, err
    assert "reset the scene" not in out


def test_real_cameras_default_to_confirming_each_step(robot, tmp_path):
    """No --confirm on a D455 rig: step. Here the replayed scene leaves nothing to decide or the step is
    asked about; either way, with nobody to answer, nothing moves."""
    config = d455_replay_config(tmp_path, robot.host)
    code, out, err = finish(start_deri("run", "--config", config, "--out", tmp_path / "run"), timeout=240)
    assert "operator confirms: step" in out
    assert motions(robot.state()) == []


@pytest.mark.parametrize("value, why", [
    ("[0, -90, 90, -90, -90, 0]", "outside the workspace box"),  # UR's home pose: the tool outside the box
    ("[0, -90, 90]", "must be a list of 6 numbers"),
    ("[0, -90, 90, -90, -90, 400]", "at most +-360"),
])
def test_a_ready_pose_the_rig_cannot_start_from_is_refused_naming_the_key(tmp_path, value, why):
    from app.core.errors import UserError
    from app.rig.config import load_rig_config

    path = rig_toml(tmp_path, f'robot = "ur5e"\ncamera = "fake"\n[[agents]]\nhost = "127.0.0.2"\n'
                              f'ready_joints_deg = {value}\n')
    with pytest.raises(UserError, match=rf"agents\[0\]\.ready_joints_deg: .*{re.escape(why)}"):
        load_rig_config(path)


def test_a_configured_ready_pose_is_the_one_the_run_goes_to(robot_at_home, tmp_path):
    from app.core.ur5e import tool_down_pose
    from app.hardware.ur5e import kinematics as ur5e
    from app.hardware.ur5e.pose import pose_to_matrix

    q = ur5e.inverse(tool_down_pose((0.1, 0.45, 0.35)), np.radians(READY_Q_DEG),
                     pose_to_matrix((0, 0, 0.17, 0, 0, 0)))
    degrees = np.round(np.degrees(q), 2).tolist()
    config = rig_toml(tmp_path, f'robot = "ur5e"\ncamera = "fake"\nready_joints_deg = {degrees}\n'
                                f'[settings]\nmax_steps = 1\n[[agents]]\nhost = "{robot_at_home.host}"\n')
    code, out, err = finish(start_deri("run", "--config", config, "--plan-only", "--out", tmp_path / "run"),
                            timeout=240)
    assert code == 0, err  # plan only: it does not go there at all
    assert motions(robot_at_home.state()) == []
    code, out, err = finish(start_deri("run", "--config", config, "--out", tmp_path / "run"), timeout=240)
    assert code == 0, err
    [ready] = [e for e in events(tmp_path / "run") if e["type"] == "ready_pose"]
    assert np.allclose(ready["to_deg"], degrees, atol=0.01)


def test_with_a_human_partner_the_ready_move_waits_for_the_robots_turn(robot_at_home, tmp_path):
    code, out, err = run_on(robot_at_home, tmp_path, "--human", "camera")
    assert code == 0, err
    kinds = [e["type"] for e in events(tmp_path)]
    assert "ready_pose" in kinds and kinds.index("turn_wait") < kinds.index("ready_pose")
