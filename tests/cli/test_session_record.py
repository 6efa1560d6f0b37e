"""A study record that holds up, through `deri session ...` and `deri run --session` as a lab uses them:
no name or contact detail anywhere under the session root or in the export; a completed session is
never run again; a killed run reads "interrupted", resumes as a numbered attempt and only the attempt
that finished an episode counts; the calibration hash is over the files the rig loads and the serials
are the devices' own (the real ur-rtde client against the loopback controller emulator, a RealSense
recording through the real pyrealsense2)."""

import csv
import hashlib
import json
import os
import signal
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]
NAME, CONSENT_EMAIL = "Zebulon Quuxworth", "zeb.quux@example.org"  # typed at consent, for the key file
SURVEY_EMAIL, PHONE = "zq.private@mailbox.example", "+44 20 7946 0958"  # typed into a survey comment
SECRETS = (NAME, CONSENT_EMAIL, SURVEY_EMAIL, PHONE, "2079460958", "mailbox.example")
FAST = ["--policy", "tda"]


def deri(*args, stdin="", timeout=600):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(DERI + [str(a) for a in args], input=stdin, capture_output=True, text=True, env=env,
                          timeout=timeout)


def error_lines(result) -> list[str]:
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    return [line for line in result.stderr.splitlines() if line.strip()]


def survey_answers(comment: str, keep: str) -> str:
    """Five answers; question 2's comment is `comment`, and `keep` the experimenter's answer when it is flagged."""
    return f"y\nhelpful\ny\n{comment}\n{keep}\nn\n\nn\n\ny\nwanted it faster\n"


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines() if line.startswith("{")]


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def archive_files(path: Path) -> dict[str, bytes]:
    with tarfile.open(path) as tar:
        return {m.name: tar.extractfile(m).read() for m in tar.getmembers() if m.isfile()}


def rows(path: Path) -> list[dict]:
    with open(path, encoding="utf-8") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """P001: consent with a name and an e-mail for the key file, a run with the simulated partner, a
    survey comment holding an e-mail address and a phone number (not kept); P002: a comment with a
    long number the experimenter keeps; then the export."""
    base = tmp_path_factory.mktemp("record")
    root, key, out = base / "root", base / "lab" / "key.csv", base / "exports"
    made = deri("session", "new", "--study", "pilot", "--root", root, "--key-file", key,
                stdin=f"y\n{NAME}\n{CONSENT_EMAIL}\n")
    assert made.returncode == 0, made.stderr
    folder = root / "pilot" / "P001"
    comment = f"nice; call me on {PHONE} or write to {SURVEY_EMAIL}"
    run = deri("run", "--fake", *FAST, "--human", "sim", "--human-timeout", "1", "--episodes", "1", "--max-steps", "2",
               "--session", folder, stdin=survey_answers(comment, "n"))
    assert run.returncode == 0, run.stderr
    assert "seems to hold an e-mail address and a phone number" in run.stdout
    assert deri("session", "new", "--study", "pilot", "--root", root, stdin="y\n").returncode == 0
    kept = deri("session", "survey", "--study", "pilot", "--participant", "P002", "--root", root,
                stdin=survey_answers("the box stopped at 1234567 ticks", "y"))
    assert kept.returncode == 0, kept.stderr
    export = deri("session", "export", "--study", "pilot", "--root", root, "--out", out)
    assert export.returncode == 0, export.stderr
    return root, folder, key, out, export


def test_no_name_or_contact_detail_under_the_root_or_in_the_export(study):
    root, folder, key, out, export = study
    assert NAME in key.read_text() and CONSENT_EMAIL in key.read_text()  # the lab's key, outside the root
    files = {str(p): p.read_bytes() for base in (root, out) for p in base.rglob("*") if p.is_file()}
    files.update({f"archive:{name}": data for name, data in archive_files(out / "pilot.tar.gz").items()})
    assert any(name.endswith("P001/survey.json") for name in files) and any(".jpg" in n for n in files)
    for name, data in files.items():
        for secret in SECRETS:
            assert secret.encode() not in data, (secret, name)
    stored = json.loads((folder / "survey.json").read_text())["answers"][1]
    assert stored["screened"] == ["e-mail address", "phone number"] and stored["kept_as_typed"] is False
    assert stored["comment"] == "nice; call me on [phone number removed] or write to [e-mail address removed]"
    exported = json.loads(archive_files(out / "pilot.tar.gz")["pilot/P001/survey.json"])["answers"][1]
    assert exported["comment"] == "" and exported["left_out_of_export"] == ["e-mail address", "phone number"]
    assert "P001: the comment on question 2 is left out" in export.stdout
    assert "P001, question 2: e-mail address, phone number" in (out / "pilot_report.md").read_text()


def test_a_flagged_comment_the_experimenter_keeps_is_stored_and_exported_as_typed(study):
    root, _, _, out, _ = study
    stored = json.loads((root / "pilot" / "P002" / "survey.json").read_text())["answers"][1]
    assert stored == {**stored, "comment": "the box stopped at 1234567 ticks", "screened": ["phone number"],
                      "kept_as_typed": True}
    exported = json.loads(archive_files(out / "pilot.tar.gz")["pilot/P002/survey.json"])["answers"][1]
    assert exported["comment"] == "the box stopped at 1234567 ticks"


def test_the_export_tables_account_for_every_step_human_action_wait_and_stop_in_the_log(study):
    _, folder, _, out, _ = study
    log = events(folder)
    steps = [e for e in log if e["type"] == "step"]
    table = rows(out / "pilot_steps.csv")
    assert [(r["participant"], int(r["step"]), r["attempt"]) for r in table] == [("P001", s["step"], "1") for s in steps]
    times = [0.0] + [s["time"] for s in steps]
    assert [float(r["task_time_s"]) for r in table] == pytest.approx(np.diff(times), abs=1e-3)
    assert [r["stops_for_human"] for r in table] == [str(int(s["aborted"])) for s in steps]
    [session] = [r for r in rows(out / "pilot_sessions.csv") if r["participant"] == "P001"]
    humans = [e for e in log if e["type"] == "human"]
    waits = [e["waited_s"] for e in log if e["type"] == "turn_wait"]
    assert humans and waits, "the simulated partner neither acted nor was waited for"
    assert int(session["human_actions"]) == len(humans)
    assert float(session["human_active_s"]) == pytest.approx(sum(h["end"] - h["start"] for h in humans), abs=1e-3)
    assert float(session["wait_s"]) == pytest.approx(sum(waits), abs=1e-3)
    assert int(session["stops_for_human"]) == len([e for e in log if e["type"] == "human_stop"])
    assert session["status"] == "complete" and session["attempts"] == "1" and session["calibration"] == "simulator"
    meta = json.loads((folder / "session.json").read_text())
    manifest = json.loads((out / "pilot_manifest.json").read_text())
    for record in (meta["attempts"][0]["provenance"], manifest["provenance"],
                   json.loads((folder / "summary.json").read_text())["provenance"]):
        assert {"mujoco", "numpy", "opencv-python-headless", "torch", "ur_rtde", "pyrealsense2"} <= set(record["libraries"])
        assert record["git_commit"] or record["deri"]
    assert session["git_commit"] == (meta["attempts"][0]["provenance"]["git_commit"] or "")


def test_a_completed_session_is_not_run_again_with_other_parameters(study):
    _, folder, _, _, _ = study
    before = snapshot(folder)
    again = deri("run", "--fake", *FAST, "--episodes", "2", "--seed", "9", "--max-steps", "1", "--no-survey",
                 "--session", folder)
    assert again.returncode == 1
    [line] = error_lines(again)
    assert "has run all its episodes (status complete): it is not run again" in line and "deri session new" in line
    assert snapshot(folder) == before


def test_kill_9_reads_interrupted_and_the_resumed_attempt_is_the_one_counted(tmp_path):
    root = tmp_path / "root"
    assert deri("session", "new", "--study", "pilot", "--root", root, stdin="y\n").returncode == 0
    folder = root / "pilot" / "P001"
    proc = subprocess.Popen(DERI + ["run", "--fake", *FAST, "--episodes", "2", "--max-steps", "3", "--no-survey",
                                    "--session", str(folder)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ, COLUMNS="200"))
    deadline = time.monotonic() + 400
    while time.monotonic() < deadline and proc.poll() is None:
        if (folder / "events.jsonl").exists() and any(e["type"] == "step" and e["episode_seed"] == 1
                                                       for e in events(folder)):
            break  # episode 0 is finished, episode 1 has a step: kill it mid-episode
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    first = events(folder)
    abandoned = [e for e in first if e["type"] == "step" and e["episode_seed"] == 1]
    assert abandoned and not [e for e in first if e["type"] == "episode" and e["seed"] == 1]
    assert json.loads((folder / "session.json").read_text())["status"] == "running"  # nothing ran to say otherwise

    show = deri("session", "show", "--study", "pilot", "--participant", "P001", "--root", root)
    assert show.returncode == 0 and "status: interrupted" in show.stdout, show.stdout
    listing = deri("session", "list", "--root", root)
    assert "interrupted" in listing.stdout
    resume = deri("session", "resume", "--study", "pilot", "--participant", "P001", "--root", root, "--no-survey")
    assert resume.returncode == 0, resume.stderr

    log = events(folder)
    assert all(e.get("attempt") in (1, 2) for e in log)
    assert [e["attempt"] for e in log if e["type"] == "attempt"] == [1, 2]
    assert [e["attempt"] for e in log if e["type"] == "episode"] == [1, 2]
    counted = [e for e in log if e["type"] == "step" and e["attempt"] == 2]
    assert counted and all(e["episode_seed"] == 1 for e in counted)
    meta = json.loads((folder / "session.json").read_text())
    assert [(a["number"], a["outcome"]) for a in meta["attempts"]] == [(1, "interrupted"), (2, "finished")]
    assert meta["attempts"][1]["seeds"] == [1] and meta["status"] == "run complete"
    resumed = {p.name for p in (folder / "frames" / "attempt2").iterdir()}
    assert {f"e0001_s{e['step']:03d}_a0_rgb.jpg" for e in counted} <= resumed  # beside, not over, attempt 1's

    show = deri("session", "show", "--study", "pilot", "--participant", "P001", "--root", root)
    assert "status: run complete" in show.stdout
    episode_rows = [line for line in show.stdout.splitlines() if line.startswith("│    1 │")]
    assert len(episode_rows) == 1 and "│       2 │" in episode_rows[0]  # once, from attempt 2
    attempt_row = next(line for line in show.stdout.splitlines() if line.startswith("│ 1 ") and "interrupted" in line)
    assert attempt_row.rstrip("│ ").endswith(str(len(abandoned)))  # its steps of episode 1: not counted

    out = tmp_path / "exports"
    assert deri("session", "export", "--study", "pilot", "--root", root, "--out", out).returncode == 0
    table = rows(out / "pilot_steps.csv")
    seed_0 = [e for e in first if e["type"] == "step" and e["episode_seed"] == 0]
    assert [(r["episode_seed"], r["attempt"], int(r["step"])) for r in table] == \
        [("0", "1", e["step"]) for e in seed_0] + [("1", "2", e["step"]) for e in counted]
    assert [(r["episode_seed"], r["attempt"]) for r in rows(out / "pilot_episodes.csv")] == [("0", "1"), ("1", "2")]
    [session] = rows(out / "pilot_sessions.csv")
    assert session["steps_not_counted"] == str(len(abandoned)) and session["steps"] == str(len(table))


def _calibration_file(path: Path, serial: str, residual_mm: float) -> None:
    """A complete calibration file in `deri calibrate`'s format, for camera `serial`."""
    from app.core.workspace import Workspace
    from app.perception.segmentation import ColourThresholds
    from calibration import files
    from sim_fakes.world import T_base_camera

    record = files.empty_record(path.stem, "127.0.0.2")
    record.update(
        camera={"intrinsics": {"width": 848, "height": 480, "fx": 430.0, "fy": 430.0, "cx": 423.5, "cy": 239.5},
                "depth_scale_m": 0.001, "serial": serial},
        T_base_cam=files.matrix_to_json(T_base_camera()),
        handeye={"residual_mm": residual_mm, "residual_deg": 0.1, "n_poses": 12},
        ground_plane=[0.0, 0.0, 1.0, 0.0], ground={"rms_mm": 1.0},
        colour_thresholds=files.thresholds_to_json(ColourThresholds()),
        workspace=files.workspace_to_json(Workspace(), 0.08), T_world_base=files.matrix_to_json(np.eye(4)),
        world={"method": "written by the test"})
    files.write_record(path, record)


def test_on_the_rig_the_calibration_hash_is_over_the_files_and_the_serials_are_the_devices_own(tmp_path):
    """deri run --session on a UR5e (the emulator, through ur-rtde) with a D455 recording: the session
    records the calibration file's SHA-256, the controller's serial and the recorded camera's; a
    changed calibration file changes the hash."""
    from app.cli.session import calibration_record
    from app.hardware.d455.recording import synthetic_frames, write_recording
    from app.rig.config import hardware_request, load_rig_config
    from sim_fakes.ur_controller_process import EmulatorProcess

    write_recording(tmp_path / "left.db3", synthetic_frames(40), serial="000000000001", pace=False)
    calibration = tmp_path / "left.json"
    _calibration_file(calibration, "000000000001", residual_mm=1.0)
    config = tmp_path / "rig.toml"
    config.write_text('robot = "ur5e"\ncamera = "d455"\ntarget_xy = [0.5, 0.0]\n[[agents]]\nhost = "127.0.0.2"\n'
                      'calibration = "left.json"\nreplay = "left.db3"\n')
    root = tmp_path / "root"
    assert deri("session", "new", "--study", "rig", "--root", root, stdin="y\n").returncode == 0
    folder = root / "rig" / "P001"
    with EmulatorProcess(robotiq=True) as robot:
        run = deri("run", "--config", config, "--host", robot.host, "--max-steps", "1", "--no-survey",
                   "--session", folder)
        assert run.returncode == 0, run.stderr
        serial = "20235500001"  # the emulator's, as its dashboard answers `get serial number`
    meta = json.loads((folder / "session.json").read_text())
    [agent] = meta["hardware"]["agents"]
    assert agent["arm"]["serial"] == serial and agent["arm"]["model"] == "UR5"
    assert agent["camera"]["serial"] == "000000000001" and agent["camera"]["replay"] == "left.db3"
    assert meta["hardware"]["serials"] == [serial, "000000000001"]
    [file] = meta["calibration"]["agents"]
    assert meta["calibration"]["kind"] == "files"
    assert file["file"] == "left.json" and file["sha256"] == hashlib.sha256(calibration.read_bytes()).hexdigest()
    assert meta["calibration_hash"] == meta["attempts"][0]["calibration_hash"] == meta["calibration"]["hash"]

    request, _ = hardware_request(load_rig_config(config), None, None, [], [], None, None)
    params = {"fake": False}
    assert calibration_record(params, request)["hash"] == meta["calibration_hash"]
    _calibration_file(calibration, "000000000001", residual_mm=1.5)  # a recalibration: other contents
    changed = calibration_record(params, request)
    assert changed["hash"] != meta["calibration_hash"]
    assert changed["agents"][0]["sha256"] == hashlib.sha256(calibration.read_bytes()).hexdigest()
