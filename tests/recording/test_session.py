"""Study sessions as a participant, an experimenter and an ethics board meet them."""

import json
import os
import signal
import subprocess
import sys
import tarfile
import time

import pytest

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]
NAME = "Zebulon Quuxworth"  # a participant's name, typed at consent
SURVEY_ANSWERS = "y\nhelpful\ny\n\nn\n\nn\n\ny\nwanted it faster\n"


def deri(*args, stdin="", timeout=600):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(DERI + list(args), input=stdin, capture_output=True, text=True, env=env, timeout=timeout)


def new_session(root, key_file=None, answer="y\n" + NAME + "\n\n"):  # consent, the name, no e-mail
    args = ["session", "new", "--study", "pilot", "--root", str(root)]
    if key_file is not None:
        args += ["--key-file", str(key_file)]
    return deri(*args, stdin=answer)


def test_no_consent_no_session(tmp_path):
    result = new_session(tmp_path / "root", answer="n\n")
    assert result.returncode == 1
    assert "no consent" in result.stderr
    assert not (tmp_path / "root" / "pilot").exists() or not any((tmp_path / "root" / "pilot").iterdir())
    assert new_session(tmp_path / "root", answer="").returncode == 1  # no answer at all is no consent


@pytest.mark.parametrize("args, words", [
    (["session", "new", "--study", "bad name!"], "invalid study name"),
    (["session", "show", "--study", "pilot", "--participant", "Jane"], "invalid participant ID"),
    (["session", "show", "--study", "pilot", "--participant", "P999"], "no session P999"),
])
def test_invalid_ids_get_one_clear_line(tmp_path, args, words):
    result = deri(*args, "--root", str(tmp_path))
    assert result.returncode != 0 and "Traceback" not in result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and words in lines[0]


def test_ids_count_up(tmp_path):
    for expected in ("P001", "P002"):
        result = new_session(tmp_path / "root", answer="y\n")
        assert result.returncode == 0 and expected in result.stdout


def test_session_run_survey_and_export_hold_nothing_identifying(tmp_path):
    root, key = tmp_path / "root", tmp_path / "lab-key" / "key.csv"
    assert new_session(root, key).returncode == 0
    folder = root / "pilot" / "P001"
    run = deri("run", "--fake", "--human", "sim", "--human-timeout", "1", "--episodes", "1",
               "--max-steps", "3", "--session", str(folder), stdin=SURVEY_ANSWERS)
    assert run.returncode == 0, run.stderr
    meta = json.loads((folder / "session.json").read_text())
    assert meta["status"] == "complete" and meta["consent"]["given"]
    assert {"software_version", "config_hash", "calibration_hash", "seeds", "hardware"} <= set(meta)
    survey = json.loads((folder / "survey.json").read_text())
    assert [a["yes"] for a in survey["answers"]] == [True, True, False, False, True]
    assert list(folder.glob("frames/*_rgb.jpg")) and list(folder.glob("frames/*_depth.png"))
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    assert any(e["type"] == "step" and e["actor"].startswith("robot") for e in events)
    export = deri("session", "export", "--study", "pilot", "--root", str(root), "--out", str(tmp_path / "out"))
    assert export.returncode == 0, export.stderr
    report = (tmp_path / "out" / "pilot_report.md").read_text()
    assert "| 1. Did robot actions aid" in report and "100%" in report
    csv_rows = (tmp_path / "out" / "pilot_episodes.csv").read_text().splitlines()
    assert len(csv_rows) == 2 and csv_rows[1].startswith("P001,0,")
    # The name lives only in the lab's key file, outside the root.
    assert NAME in key.read_text()
    for path in [*folder.rglob("*"), *(tmp_path / "out").rglob("*")]:
        if path.is_file():
            assert NAME.encode() not in path.read_bytes(), path
    with tarfile.open(tmp_path / "out" / "pilot.tar.gz") as tar:
        for member in tar.getmembers():
            if member.isfile():
                assert NAME.encode() not in tar.extractfile(member).read(), member.name


def test_key_file_inside_the_root_is_refused(tmp_path):
    result = new_session(tmp_path / "root", tmp_path / "root" / "key.csv")
    assert result.returncode == 1 and "outside" in result.stderr


def test_kill_9_loses_at_most_one_event_and_the_session_resumes(tmp_path):
    root = tmp_path / "root"
    assert new_session(root, answer="y\n").returncode == 0
    folder = root / "pilot" / "P001"
    env = dict(os.environ, COLUMNS="200")
    proc = subprocess.Popen(DERI + ["run", "--fake", "--episodes", "3", "--max-steps", "2", "--no-survey",
                                     "--session", str(folder)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    log = folder / "events.jsonl"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and '"type": "episode"' in log.read_text():
            break  # the first episode is finished; the second is under way
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    lines_before = log.read_text().splitlines()
    with open(log, "a") as f:  # what a kill in the middle of a write leaves behind
        f.write('{"type": "step", "episode_seed": 1, "ti')
    show = deri("session", "show", "--study", "pilot", "--participant", "P001", "--root", str(root))
    assert show.returncode == 0, show.stderr
    assert f"events.jsonl line {len(lines_before) + 1}: not valid JSON" in show.stdout
    assert "status: interrupted" in show.stdout  # its process is gone: it never finished
    resume = deri("session", "resume", "--study", "pilot", "--participant", "P001", "--root", str(root),
                  "--no-survey")
    assert resume.returncode == 0, resume.stderr
    episodes = [json.loads(line) for line in log.read_text().splitlines()[len(lines_before) + 1:]
                if line.startswith("{")]
    seeds = sorted({e["seed"] for e in episodes if e["type"] == "episode"})
    first = [json.loads(line) for line in lines_before if line.startswith("{")]
    assert sorted({e["seed"] for e in first if e["type"] == "episode"} | set(seeds)) == [0, 1, 2]
    assert json.loads((folder / "summary.json").read_text())["episodes"][-1]["seed"] == 2
    show = deri("session", "show", "--study", "pilot", "--participant", "P001", "--root", str(root))
    assert "run complete" in show.stdout
