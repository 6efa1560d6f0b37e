"""The human partner on UR5e arms: the real ur-rtde and Robotiq clients against the loopback controller
emulator, the simulated human in the world-following cameras (--camera fake) or a key pressed in the
terminal; the glove step of the calibration; the one-line refusals."""

import json
import os
import pty
import subprocess
import termios
import time

import numpy as np
import pytest

from app.control.human_activity import KeySignal
from app.control.turn_taking import turn_taking_for
from app.core.errors import UserError
from app.core.settings import Settings
from app.core.ur5e import tool_down_pose
from app.hardware.interfaces import MotionAborted
from app.rig.devices import open_episode
from app.rig.rig import AgentSpec, RigRequest
from sim_fakes.ur_controller_process import EmulatorProcess
from tests.rig.test_run_hardware import DERI, calibration_file, d455_config, error_lines, finish, start_deri


@pytest.fixture
def robot():
    with EmulatorProcess(robotiq=True) as emu:
        yield emu


def test_a_key_on_a_terminal_counts_without_enter_and_the_terminal_is_given_back_for_questions():
    master, slave = pty.openpty()
    with os.fdopen(slave, "rb", buffering=0) as stream:
        own_mode = termios.tcgetattr(slave)
        signal = KeySignal(stream).start()
        os.write(master, b"k")  # one key, no Enter
        for _ in range(100):
            if signal._pending.wait(0.05):
                break
        assert signal.take() and signal.presses == 1
        assert not termios.tcgetattr(slave)[3] & termios.ICANON  # single keys while it watches
        answers = []

        def ask(question):  # an operator's question reads a whole line, in the terminal's own mode
            answers.append(termios.tcgetattr(slave)[3] & termios.ICANON)
            return True

        assert signal.pausing(ask)("go on?")
        assert answers == [own_mode[3] & termios.ICANON] and answers[0]
        os.write(master, b"j")
        for _ in range(100):
            if signal._pending.wait(0.05):
                break
        assert signal.take()  # watching again after the question
        signal.stop()
        assert termios.tcgetattr(slave)[3] == own_mode[3]  # the terminal as it was
    os.close(master)


def test_a_line_read_from_stdin_while_keys_are_watched_is_the_readers_not_a_key_press(monkeypatch):
    import sys
    import threading

    read_end, write_end = os.pipe()
    with os.fdopen(read_end, "r") as pipe:
        monkeypatch.setattr(sys, "stdin", pipe)
        signal = KeySignal().start()  # the process's stdin, as deri run --human keys watches it
        answers = []
        question = threading.Thread(target=lambda: answers.append(sys.stdin.readline()))  # e.g. --confirm's y/n
        question.start()
        for _ in range(100):
            if signal._paused:
                break
            time.sleep(0.02)
        os.write(write_end, b"y\n")
        question.join(5)
        assert answers == ["y\n"] and not signal.take()
        os.write(write_end, b"k")
        for _ in range(100):
            if signal._pending.wait(0.05):
                break
        assert signal.take()  # watched again once the line was read
        signal.stop()
        assert sys.stdin is pipe  # given back
    os.close(write_end)


def test_the_simulated_human_appearing_mid_motion_stops_the_real_arm_and_is_logged(robot):
    settings = Settings()
    request = RigRequest(fake=False, robot="ur5e", camera="fake", n_agents=1, agents=(AgentSpec("agent0", robot.host),),
                         human="camera", human_behaviour="erratic")
    log = []
    with open_episode(request, settings, 3) as rig:
        turns = turn_taking_for(rig, request, 1.0)
        turns.attach(log.append)
        human, arm = rig.truth.human, rig.agents[0].arm
        world = human.world
        start = arm.tcp_pose()[:3, 3].copy()
        goal = start + np.array([0.25, 0.0, 0.0])
        # The partner waits right above the box (out of view) and sets off as the arm starts its slow move.
        human.park[:2] = world.box_position()[:2]
        human.position = human.park.copy()
        human.next_action = world.time + 0.5
        before = len(robot.state()["motions"])
        with pytest.raises(MotionAborted), turns.watch(arm, 0):
            arm.move_linear(tool_down_pose(goal), 0.03)  # 8 s: the hand arrives long before the end
        stopped_at = arm.tcp_pose()[:3, 3]
        assert human.in_view, "the partner never came into a camera's view"
        turns.wait_for_turn()  # the partner finishes; the robots' turn comes after the timeout
        [motion] = robot.state()["motions"][before:]
        timeline = rig.clock.timeline
    assert motion["stop_commanded"] is not None and motion["end"] is not None
    assert 0.0 < np.linalg.norm(stopped_at - start) < 0.2  # stopped part way, by the controller's own record
    [stop] = [e for e in log if e["type"] == "human_stop"]
    assert stop["agent"] == 0 and any(r.startswith("hand in camera") for r in stop["reasons"])
    assert stop["detected"] <= stop["at_rest"]
    # the controller stopped the arm after the partner was seen, and no later than the stop itself was logged
    assert motion["stop_commanded"] - timeline.t0 >= stop["detected"] - 1e-3
    assert motion["end"] - timeline.t0 <= stop["at_rest"] + 1e-3
    humans = [e for e in log if e["type"] == "human"]
    assert humans and humans[0]["start"] == stop["detected"]  # the action is logged from the moment it was seen
    [wait] = [e for e in log if e["type"] == "turn_wait"]
    assert wait["human_actions"] >= 1 and wait["end"] - humans[-1]["end"] >= 1.0


def test_a_key_pressed_mid_motion_stops_the_arm_and_is_logged(robot, tmp_path):
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(DERI + ["run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--human",
                                    "keys", "--human-timeout", "1", "--policy", "tda", "--seed", "5", "--max-steps",
                                    "2", "--out", str(tmp_path)], stdin=read_end, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    os.close(read_end)
    try:
        # The episode's first motions (the retreat, then the step's approach) : press while one runs.
        deadline, moved = time.monotonic() + 120, 0
        while time.monotonic() < deadline and proc.poll() is None:
            if robot.state()["moving"]:
                moved += 1
                if moved == 3:  # a motion well under way
                    os.write(write_end, b" ")
                    break
            time.sleep(0.05)
        assert moved == 3, "the arm never moved"
        code, _, err = finish(proc)
    finally:
        os.close(write_end)
    assert code == 0, err
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    [stop] = [e for e in events if e["type"] == "human_stop"]
    assert stop["reasons"] == ["key"]
    [human] = [e for e in events if e["type"] == "human" and e["start"] == stop["detected"]]
    assert human["reasons"] == ["key"]
    waits = [e for e in events if e["type"] == "turn_wait" and e["start"] >= stop["at_rest"]]
    assert waits and waits[0]["end"] - human["end"] >= 1.0  # the timeout after the press, before moving again
    motions = robot.state()["motions"]
    assert sum(m["stop_commanded"] is not None for m in motions) == 1


def test_the_end_of_input_with_keys_alone_stops_the_run_in_one_line_and_is_logged(robot, tmp_path):
    code, _, err = finish(start_deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--human",
                                     "keys", "--policy", "tda", "--seed", "5", "--out", tmp_path))  # stdin closed
    assert code == 1
    [line] = error_lines(err)
    assert "end of input" in line and "--human keys" in line
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert [e["type"] for e in events].count("keys_ended") == 1
    assert not [e for e in events if e["type"] == "step"]  # nothing was done without a way to hear the partner


def test_human_camera_without_a_calibrated_glove_is_one_line(tmp_path):
    calibration_file(tmp_path / "left.json", "000000000001")
    code, _, err = finish(start_deri("run", "--config", d455_config(tmp_path, ""), "--human", "camera",
                                       "--out", tmp_path / "run"), timeout=60)
    assert code == 1
    [line] = error_lines(err)
    assert "--human camera" in line and "left.json" in line and "--steps glove" in line


def test_human_camera_with_the_watching_camera_absent_is_one_line(tmp_path):
    from calibration import files

    path = calibration_file(tmp_path / "left.json", "000000000001")
    record = files.read_record(path)
    record["glove"] = {"range": {"hue": [100, 125], "sat_min": 120, "val_min": 50}}
    files.write_record(path, record)
    code, _, err = finish(start_deri("run", "--config", d455_config(tmp_path, ""), "--human", "camera+keys",
                                       "--out", tmp_path / "run"), timeout=60)
    assert code == 1
    [line] = error_lines(err)
    assert "000000000001" in line and "connected" in line


@pytest.mark.parametrize("args, words", [
    (["--fake", "--human", "camera"], "--human sim"),
    (["--robot", "ur5e", "--host", "127.0.0.247", "--camera", "fake", "--human", "sim"], "add --fake"),
])
def test_a_partner_mode_for_the_other_world_is_one_line(args, words, tmp_path):
    code, _, err = finish(start_deri("run", *args, "--out", tmp_path), timeout=60)
    assert code != 0
    [line] = error_lines(err)
    assert words in line


def test_the_glove_step_fits_a_range_that_sees_the_glove_and_not_the_scene(tmp_path):
    from rich.console import Console

    from app.perception.segmentation import ColourThresholds, HSVRange, hand_mask
    from calibration import files
    from calibration.colours import GLOVE_FALSE_SHARE, fit_glove
    from calibration.devices import open_fake_devices
    from calibration.wizard import Wizard, WizardIO

    settings = Settings()
    devices = open_fake_devices(2, 4, settings, lambda text: None)
    try:
        Wizard(devices, settings, tmp_path, WizardIO(Console(quiet=True), yes=True)).run(["glove"])
        scene = devices.scene
        scene.show(frozenset({"glove"}))
        with_glove = [scene.read(i) for i in range(2)]
        scene.show(frozenset({"rope", "box", "indicator"}))
        without = [scene.read(i) for i in range(2)]
    finally:
        devices.close()
    for i in range(2):
        glove = files.read_record(tmp_path / f"agent{i}.json")["glove"]["range"]
        assert glove["hue"][0] <= 111 <= glove["hue"][1]  # the glove's blue (0.15, 0.35, 0.90): hue 111 of 180
        fitted = ColourThresholds(hand=HSVRange(tuple(glove["hue"]), glove["sat_min"], glove["val_min"]))
        seen = int(hand_mask(with_glove[i], fitted).sum())
        assert seen > 200
        # the scene alone: a few edge pixels at most, far below what counts as a hand in view
        assert int(hand_mask(without[i], fitted).sum()) <= GLOVE_FALSE_SHARE * 848 * 480 < 0.1 * seen
    assert (tmp_path / "agent0_glove.png").stat().st_size > 10_000
    with pytest.raises(UserError, match="glove colour"):
        blue = np.zeros((120, 212, 3), np.uint8)
        blue[:60] = (40, 90, 230)  # a scene whose floor is glove-coloured: no glove can be told from it
        fit_glove(np.zeros_like(blue), np.where(np.arange(212)[None, :, None] < 100, blue, 0).astype(np.uint8), blue)
