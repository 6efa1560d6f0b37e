"""The live view as a user meets it: `deri run --rrd` on the fake world, read back with rerun's own
reader (and its CLI's verify), `--view` where no viewer can start, and a study session's view.rrd."""

import json
import os
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

import pytest

from app.recording.rerun_recording import VIEWER_PORT, RerunRecording

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]
MAPS = ("d", "s", "r", "v", "p")


def headless_env(**extra):
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    return {**env, "COLUMNS": "200", **extra}


def deri(*args, stdin="", env=None):
    return subprocess.run(DERI + [str(a) for a in args], input=stdin, capture_output=True, text=True,
                          env=env or headless_env(), timeout=600, check=False)


def viewer_listening() -> bool:
    try:
        with socket.create_connection(("127.0.0.1", VIEWER_PORT), timeout=0.3):
            return True
    except OSError:
        return False


def rows(rrd: Path) -> dict[str, list[dict]]:
    """Per entity path, one dict per logged row: its timelines and the components it holds."""
    from rerun.chunk import RrdReader

    out: dict[str, list[dict]] = {}
    for chunk in RrdReader(rrd).stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        timelines = [n for n in ("step", "episode", "episode_step", "clock") if n in names]
        data = [n for n in names if ":" in n]
        for i in range(batch.num_rows):
            row = {n: batch.column(n)[i].value if n == "clock" else batch.column(n)[i].as_py()  # clock: ns
                   for n in timelines}
            row["components"] = {n for n in data if batch.column(n)[i].is_valid}
            if "LineStrips3D:strips" in row["components"]:
                row["strips"] = len(batch.column("LineStrips3D:strips")[i].as_py())
            if "Scalars:scalars" in row["components"]:
                row["scalar"] = batch.column("Scalars:scalars")[i].as_py()[0]
            out.setdefault(chunk.entity_path, []).append(row)
    return out


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


def by_step(entity_rows: list[dict], component: str) -> Counter:
    return Counter((r["episode"], r["episode_step"]) for r in entity_rows if component in r["components"])


@pytest.fixture(scope="module")
def learned_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("live")
    rrd = out / "view" / "run.rrd"
    result = deri("run", "--fake", "--episodes", "2", "--seed", "3", "--max-steps", "3", "--out", out / "run",
                  "--rrd", rrd)
    assert result.returncode == 0, result.stderr
    return out / "run", rrd, result


def test_the_rrd_holds_every_steps_chosen_pull_once(learned_run):
    folder, rrd, result = learned_run
    assert rrd.read_bytes()[:4] == b"RRF2" and f"the view in {rrd}" in " ".join(result.stdout.split())  # rich wraps long lines
    steps = Counter((e["episode_seed"], e["step"]) for e in events(folder) if e["type"] == "step")
    assert steps and {seed for seed, _ in steps} == {3, 4}
    chosen = by_step(rows(rrd)["/world/chosen_pull"], "LineStrips3D:strips")
    assert chosen == steps  # one chosen pull per step, on the step it was executed as


def test_the_rrd_carries_its_layout_for_the_viewer(learned_run):
    from rerun.chunk import RrdReader

    _, rrd, _ = learned_run
    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1


def test_every_candidate_and_the_five_maps_of_every_decision_are_in_the_rrd(learned_run):
    folder, rrd, _ = learned_run
    logged = rows(rrd)
    decisions = {(e["episode_seed"], e["step"]): e["decision"] for e in events(folder)
                 if e["type"] in ("step", "no-action") and "decision" in e}
    assert decisions
    candidates = Counter()
    for path, entity in logged.items():
        if path.endswith("/candidates"):
            for r in entity:
                if "strips" in r:
                    candidates[(r["episode"], r["episode_step"])] += r["strips"]
    assert candidates == Counter({key: d["candidates"] for key, d in decisions.items()})
    for name in MAPS:  # one map per agent that took part in the decision (its subgoal is in the log)
        maps = Counter()
        for path, entity in logged.items():
            if path.endswith(f"/maps/{name}"):
                maps += Counter((r["episode"], r["episode_step"]) for r in entity if r["components"] - {
                    "AnnotationContext:context"})
        assert maps == Counter({key: len(d["subgoals_base"]) for key, d in decisions.items()}), name


def test_the_rrd_holds_each_agents_colour_depth_and_segmentation_per_observation_and_the_box_path(learned_run):
    folder, rrd, _ = learned_run
    logged = rows(rrd)
    episodes = {e["seed"]: e["steps"] for e in events(folder) if e["type"] == "episode"}
    observations = sum(steps + 1 for steps in episodes.values())  # before the first step and after each
    for agent in (0, 1):
        for kind, component in (("rgb", "EncodedImage:blob"), ("depth", "DepthImage:buffer"),
                                ("segmentation", "SegmentationImage:buffer")):
            entity = logged[f"/world/agent_{agent}/camera/{kind}"]
            assert sum(component in r["components"] for r in entity) == observations, (agent, kind)
    path = [r for r in logged["/world/box_path"] if "strips" in r]
    assert len(path) == observations
    assert max(r["step"] for r in path) == observations - 1  # the shared timeline runs on across episodes


def test_the_wheels_cli_verifies_the_rrd(learned_run):
    _, rrd, _ = learned_run
    rerun = Path(sys.executable).with_name("rerun")
    verify = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            env=headless_env(CI="true"), timeout=300, check=False)
    assert verify.returncode == 0 and "verified without error" in verify.stdout + verify.stderr


@pytest.mark.skipif(viewer_listening(), reason=f"a Rerun viewer listens on {VIEWER_PORT} here")
def test_view_without_a_viewer_is_one_line_and_the_rrd_is_still_written(tmp_path):
    rrd = tmp_path / "view.rrd"
    result = deri("run", "--fake", "--policy", "tda", "--max-steps", "2", "--out", tmp_path / "run", "--view",
                  "--rrd", rrd)
    assert result.returncode == 0, result.stderr
    said = [line for line in (result.stdout + result.stderr).splitlines() if "--view" in line]
    assert said == [(f"--view: no viewer can start here (no display, and none listening on 127.0.0.1:{VIEWER_PORT}); "
                     f"the view is saved to {rrd}")]
    assert "Traceback" not in result.stderr
    steps = Counter((e["episode_seed"], e["step"]) for e in events(tmp_path / "run") if e["type"] == "step")
    assert steps and by_step(rows(rrd)["/world/chosen_pull"], "LineStrips3D:strips") == steps


@pytest.mark.skipif(viewer_listening(), reason=f"a Rerun viewer listens on {VIEWER_PORT} here")
def test_view_alone_without_a_viewer_says_how_to_keep_it_and_runs(tmp_path):
    result = deri("run", "--fake", "--policy", "tda", "--max-steps", "1", "--out", tmp_path / "run", "--view")
    assert result.returncode == 0, result.stderr
    said = [line for line in (result.stdout + result.stderr).splitlines() if "--view" in line]
    assert len(said) == 1 and said[0].endswith("; add --rrd FILE to keep it")
    assert not list(tmp_path.rglob("*.rrd"))


@pytest.mark.skipif(viewer_listening(), reason=f"a Rerun viewer listens on {VIEWER_PORT} here")
def test_a_viewer_that_dies_at_start_is_one_notice_and_the_file_still_works(tmp_path, monkeypatch):
    monkeypatch.setenv("DISPLAY", ":97")  # no X server answers there: the real viewer starts and exits
    rrd = tmp_path / "v.rrd"
    recording = RerunRecording(rrd, view=True)
    recording.at(0, 0, 0, 0.0)
    recording.note("one line")
    recording.close()
    assert recording.notice.startswith("--view: the Rerun viewer did not start (it exited: ")
    assert recording.notice.endswith(f"); the view is saved to {rrd}") and "\n" not in recording.notice
    assert len(rows(rrd)["/log"]) == 1


def test_an_rrd_that_cannot_be_written_is_one_line_before_anything_moves(tmp_path):
    result = deri("run", "--fake", "--policy", "tda", "--max-steps", "1", "--out", tmp_path / "run",
                  "--rrd", tmp_path)  # a folder
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and f"--rrd {tmp_path}: cannot write there" in lines[0]
    assert not (tmp_path / "run" / "events.jsonl").exists()


def test_a_study_session_saves_its_view_beside_its_log_with_the_human_partner(tmp_path):
    root = tmp_path / "root"
    assert deri("session", "new", "--study", "pilot", "--root", root, stdin="y\n\n").returncode == 0
    folder = root / "pilot" / "P001"
    run = deri("run", "--fake", "--policy", "tda", "--human", "sim", "--human-timeout", "1", "--max-steps", "3",
               "--session", folder, "--no-survey")
    assert run.returncode == 0, run.stderr
    logged = rows(folder / "view.rrd")
    log = events(folder)
    steps = Counter((e["episode_seed"], e["step"]) for e in log if e["type"] == "step")
    assert steps and by_step(logged["/world/chosen_pull"], "LineStrips3D:strips") == steps
    human = [e for e in log if e["type"] == "human"]
    activity = [r["scalar"] for r in logged.get("/human/activity", [])]
    assert human and activity == [1.0, 0.0] * len(human)  # each human action, from its start to its end
    waits = [e for e in log if e["type"] == "turn_wait"]
    assert len(logged.get("/human/robots_waiting", [])) == 2 * len(waits) and waits


def test_a_run_on_the_emulated_ur5e_under_the_simulated_camera_saves_its_view(tmp_path):
    from sim_fakes.ur_controller_process import EmulatorProcess

    rrd = tmp_path / "rig.rrd"
    with EmulatorProcess(robotiq=True) as robot:  # the real ur-rtde and Robotiq clients against the emulator
        result = deri("run", "--robot", "ur5e", "--host", robot.host, "--camera", "fake", "--seed", 5,
                      "--max-steps", 2, "--out", tmp_path / "run", "--rrd", rrd)
    assert result.returncode == 0, result.stderr
    logged = rows(rrd)
    steps = Counter((e["episode_seed"], e["step"]) for e in events(tmp_path / "run") if e["type"] == "step")
    assert steps and by_step(logged["/world/chosen_pull"], "LineStrips3D:strips") == steps
    assert any("EncodedImage:blob" in r["components"] for r in logged["/world/agent_0/camera/rgb"])
    assert any(r["components"] - {"AnnotationContext:context"} for r in logged["/agent_0/maps/p"])


@pytest.fixture
def tiny_disk(tmp_path):
    """A 1 MiB tmpfs: a few camera frames fill it."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    where = tmp_path / "tiny"
    where.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(where)], capture_output=True,
                          check=False)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")
    yield where
    subprocess.run(["umount", "-l", str(where)], check=False)


def test_an_rrd_on_a_full_disk_is_one_line_after_the_run_and_the_run_keeps_its_log(tmp_path, tiny_disk):
    rrd = tiny_disk / "view.rrd"
    result = deri("run", "--fake", "--policy", "tda", "--max-steps", "2", "--out", tmp_path / "run", "--rrd", rrd)
    assert result.returncode == 0, result.stderr
    said = [line for line in (result.stdout + result.stderr).splitlines() if "--rrd" in line]
    assert len(said) == 1 and said[0].startswith(f"--rrd: {rrd} is incomplete (rerun's file writer stopped")
    assert not result.stderr.strip()  # none of rerun's own log lines
    assert [e for e in events(tmp_path / "run") if e["type"] == "step"]


def test_a_resumed_session_run_saves_its_view_beside_the_first_not_over_it(tmp_path):
    from app.control.live_view import session_rrd

    assert session_rrd(tmp_path) == tmp_path / "view.rrd"
    (tmp_path / "view.rrd").write_bytes(b"RRF2")
    assert session_rrd(tmp_path) == tmp_path / "view-2.rrd"
    (tmp_path / "view-2.rrd").write_bytes(b"RRF2")
    assert session_rrd(tmp_path) == tmp_path / "view-3.rrd"
