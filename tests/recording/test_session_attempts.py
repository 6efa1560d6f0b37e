"""Attempts of a study session: which process ran one and whether it still runs, the attempt stamped on
every event, and the log read as a study counts it (only the attempt that finished an episode)."""

import json
import os
import socket
import subprocess
import sys

import pytest

from app.core.errors import UserError
from app.recording.event_log import EventLog
from app.recording.session import Session, create_session, process_state, read_log, this_process


def test_a_process_that_ended_is_gone_and_this_one_is_alive():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    assert process_state({**this_process(), "pid": child.pid}) == "gone"
    assert process_state(this_process()) == "alive"


def test_a_later_process_given_the_same_pid_is_not_the_one_recorded():
    record = this_process()
    assert process_state({**record, "process_start": record["process_start"] - 1}) == "gone"


def test_a_zombie_is_gone():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    try:
        os.waitid(os.P_PID, child.pid, os.WEXITED | os.WNOWAIT)  # ended, not yet reaped
        assert process_state({**this_process(), "pid": child.pid, "process_start": None}) == "gone"
    finally:
        child.wait()


def test_another_host_or_another_boot():
    record = this_process()
    assert process_state({**record, "host": socket.gethostname() + "-elsewhere"}) == "unknown"
    assert process_state(None) == "unknown"
    if record["boot_id"] is not None:
        assert process_state({**record, "boot_id": "an-earlier-boot"}) == "gone"


@pytest.fixture
def session(tmp_path) -> Session:
    session = create_session(tmp_path / "root", "pilot", None, None)
    session.update(run={"fake": True, "robot": None, "camera": None, "agents": 2, "episodes": 2, "seed": 0,
                        "policy": "tda", "human": "none", "human_behaviour": "cooperative", "human_timeout": 5.0},
                   seeds=[0, 1])
    return session


def test_attempts_are_numbered_stamped_on_their_events_and_closed_by_the_status(session):
    assert session.begin_attempt({"seeds": [0, 1]}) == 1
    with EventLog(session.events_path, stamp=session.event_stamp()) as log:
        log.write({"type": "step", "episode_seed": 0, "step": 1, "agent": 0, "time": 3.0})
    session.update(status="interrupted")
    assert session.begin_attempt({"seeds": [1]}) == 2
    session.update(status="run complete")
    lines = [json.loads(line) for line in session.events_path.read_text().splitlines()]
    assert [(e["type"], e["attempt"]) for e in lines] == [("attempt", 1), ("step", 1), ("attempt", 2)]
    meta = session.meta()
    assert [(a["number"], a["outcome"], a["seeds"]) for a in meta["attempts"]] == \
        [(1, "interrupted", [0, 1]), (2, "finished", [1])]
    assert meta["attempts"][0]["ended"] and meta["attempts"][0]["pid"] == os.getpid()


def test_a_running_attempt_whose_process_is_gone_reads_interrupted_and_is_settled(session):
    session.begin_attempt({})
    meta = session.meta()
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    meta["attempts"][0].update(pid=child.pid, process_start=None)
    session.update(attempts=meta["attempts"], status="running")
    assert session.meta()["status"] == "running" and session.status() == "interrupted"
    settled = session.settle_interrupted()
    assert settled["status"] == "interrupted" and settled["attempts"][0]["outcome"] == "interrupted"
    assert settled["attempts"][0]["found"].startswith("process gone")


def test_a_session_running_now_is_not_started_again(session):
    session.begin_attempt({})  # this process: alive
    with pytest.raises(UserError, match=f"is running now \\(pid {os.getpid()} on "):
        session.settle_interrupted()


def write_log(path, events):
    path.write_text("".join(json.dumps(e) + "\n" for e in events))


def step(seed, number, time, attempt=None, **more):
    event = {"type": "step", "episode_seed": seed, "step": number, "agent": 0, "time": time, "aborted": False,
             "grasped": True, "refused": None, "distance": 0.5, **more}
    return event if attempt is None else {**event, "attempt": attempt}


def episode(seed, steps, attempt=None):
    event = {"type": "episode", "seed": seed, "success": False, "reason": "step-limit", "steps": steps,
             "shortest_offset": 0.4, "final_offset": 0.5}
    return event if attempt is None else {**event, "attempt": attempt}


def test_only_the_attempt_that_finished_an_episode_counts(tmp_path):
    log = tmp_path / "events.jsonl"
    write_log(log, [
        step(0, 1, 4.0, 1), episode(0, 1, 1),
        step(1, 1, 5.0, 1), step(1, 2, 9.0, 1),  # killed here
        {"type": "human", "episode_seed": 1, "start": 1.0, "end": 3.0, "attempt": 2},
        {"type": "turn_wait", "episode_seed": 1, "waited_s": 7.5, "attempt": 2},
        {"type": "human_stop", "episode_seed": 1, "agent": 0, "at_rest": 8.0, "attempt": 2},
        step(1, 1, 10.0, 2, aborted=True),
        {"type": "protective_stop", "episode_seed": 1, "step": 2, "time": 12.0, "attempt": 2},
        {"type": "operator", "episode_seed": 1, "step": 2, "answer": "yes", "attempt": 2},
        step(1, 2, 16.0, 2), episode(1, 2, 2),
    ])
    read = read_log(log)
    assert read.bad == [] and read.not_counted == {1: 2}
    assert [(e["seed"], e["attempt"], e["task_time_s"]) for e in read.episodes] == [(0, 1, 4.0), (1, 2, 16.0)]
    assert [(r.seed, r.attempt, r.step, r.task_time_s) for r in read.steps] == \
        [(0, 1, 1, 4.0), (1, 2, 1, 10.0), (1, 2, 2, 6.0)]
    first, second = read.steps[1], read.steps[2]
    assert (first.human_actions, first.human_active_s, first.wait_s, first.stops_for_human) == (1, 2.0, 7.5, 1)
    assert (second.human_actions, second.wait_s, second.interventions) == (0, None, 1)  # a yes is no intervention


def test_a_log_from_before_attempts_drops_a_killed_runs_steps_of_an_episode_begun_again(tmp_path):
    log = tmp_path / "events.jsonl"
    write_log(log, [step(0, 1, 4.0), step(0, 2, 8.0), step(0, 1, 3.0), episode(0, 1)])
    read = read_log(log)
    assert [(r.step, r.time) for r in read.steps] == [(1, 3.0)] and read.not_counted == {None: 2}


def test_a_bad_step_or_human_event_is_named_and_the_rest_counted(tmp_path):
    log = tmp_path / "events.jsonl"
    write_log(log, [step(0, "one", 1.0), {"type": "human", "episode_seed": 0, "start": "soon", "end": 2.0},
                    {**step(0, 1, 2.0), "attempt": 0}, step(0, 1, 2.0), episode(0, 1)])
    read = read_log(log)
    assert [number for number, _ in read.bad] == [1, 2, 3]
    assert "'step' is 'one'" in read.bad[0][1] and "'start' is 'soon'" in read.bad[1][1]
    assert "'attempt' is 0" in read.bad[2][1]
    assert len(read.steps) == 1 and read.episodes[0]["steps"] == 1


def test_a_resumed_attempts_frames_do_not_write_over_an_earlier_attempts(session):
    import numpy as np

    from app.core.frames import Frame, Intrinsics

    frame = Frame(np.zeros((4, 6, 3), np.uint8), np.ones((4, 6)), Intrinsics(6, 4, 5.0, 5.0, 2.5, 1.5), 0.0)
    session.begin_attempt({})
    session.frame_sink(1, 2)(0, frame)
    session.update(status="interrupted")
    session.begin_attempt({})
    session.frame_sink(1, 2)(0, frame)
    names = sorted(str(p.relative_to(session.frames_dir)) for p in session.frames_dir.rglob("*.*"))
    assert names == ["attempt2/e0001_s002_a0_depth.png", "attempt2/e0001_s002_a0_rgb.jpg",
                     "e0001_s002_a0_depth.png", "e0001_s002_a0_rgb.jpg"]
