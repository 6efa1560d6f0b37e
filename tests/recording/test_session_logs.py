"""Damaged or hostile session files, as `deri session show`, `list`, `export` and `resume` meet them:
each file read bounded and checked, so that a bad session.json is one line, a bad log line or survey
is named while the rest is shown, and in `list` and `export` one bad session is one flagged row or
line beside the good ones, never a traceback, a hang or an empty table.

Every case starts from a real session (a `deri run --fake` and its survey) and is read by real `deri`
subprocesses."""

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]
SURVEY_ANSWERS = "y\nhelpful\ny\n\nn\n\nn\n\ny\nwanted it faster\n"


def deri(*args, stdin="", timeout=120):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(DERI + [str(a) for a in args], input=stdin, capture_output=True, text=True, env=env,
                          timeout=timeout)


def episode(**changes) -> str:
    record = {"type": "episode", "seed": 9, "success": True, "reason": "reached", "steps": 2,
              "shortest_offset": 0.05, "final_offset": 0.06, **changes}
    return json.dumps(record)


DEEP = "[" * 100_000 + "]" * 100_000
# (name, file, what to write: text, or a callable taking the file's path, expected words)
EVENT_CASES = [
    ("deep-line", DEEP + "\n", "nested more than 32"),
    ("int-5000-digits", episode().replace('"final_offset": 0.06', '"final_offset": ' + "9" * 5000) + "\n",
     "not valid JSON"),
    ("int-4000-digits", episode().replace('"final_offset": 0.06', '"final_offset": ' + "9" * 4000) + "\n",
     "'final_offset' is 99999"),
    ("string-for-number", episode(final_offset="far") + "\n", "'final_offset' is 'far', not a finite number"),
    ("bool-for-number", episode(steps=True) + "\n", "'steps' is True, not a whole number"),
    ("negative-steps", episode(steps=-3) + "\n", "'steps' is -3"),
    ("nan-offset", episode().replace('"final_offset": 0.06', '"final_offset": NaN') + "\n",
     "'final_offset' is nan, not a finite number"),
    ("list-for-seed", episode(seed=[1, 2]) + "\n", "'seed' is [1, 2], not a whole number"),
    ("truncated-line", episode()[:40], "not valid JSON"),
    ("not-utf8", b'{"type": "episode", "reason": "\xff\xfe"}\n', "not UTF-8"),
    ("line-over-1mib", '{"type": "step", "pad": "' + "x" * (2 << 20) + '"}\n', "longer than the 1048576 bytes"),
    ("not-an-object", "[1, 2, 3]\n", "not an event object with a type"),
]
META_CASES = [
    ("meta-deep", DEEP, "nested more than 32"),
    ("meta-int-5000-digits", lambda meta: json.dumps(meta).replace('"format": 1', '"format": ' + "9" * 5000),
     "not valid JSON"),
    ("meta-format-string", lambda meta: json.dumps({**meta, "format": "1"}), "format '1' is not the supported 1"),
    ("meta-seeds-string", lambda meta: json.dumps({**meta, "seeds": "abc"}), "'seeds' is 'abc'"),
    ("meta-status-markup", lambda meta: json.dumps({**meta, "status": "[/oops]"}), "'status' is '[/oops]'"),
    ("meta-run-episodes", lambda meta: json.dumps({**meta, "run": {**meta["run"], "episodes": 10 ** 12}}),
     "'run.episodes' is 1000000000000"),
    ("meta-not-an-object", '"study"', "not a JSON object"),
    ("meta-truncated", lambda meta: json.dumps(meta)[:100], "not valid JSON"),
    ("meta-other-participant", lambda meta: json.dumps({**meta, "participant": "P001"}),
     "'participant' is 'P001' but the folder says"),
]
SURVEY_CASES = [
    ("survey-yes-maybe", '{"answers": [{"yes": "maybe", "comment": ""}]}', "'answers[1].yes' is 'maybe'"),
    ("survey-truncated", '{"answers": [', "not valid JSON"),
    ("survey-no-comment-key", '{"answers": [{"yes": true}]}', None),  # accepted: the comment is optional
]
SPECIAL_CASES = [  # what a path can be instead of a file
    ("events-dev-zero", "events.jsonl", "dev-zero", "events.jsonl: not a regular file"),
    ("events-fifo", "events.jsonl", "fifo", "events.jsonl: not a regular file"),
    ("events-sparse-300mib", "events.jsonl", "sparse", "more than the 268435456 accepted"),
    ("meta-dev-zero", "session.json", "dev-zero", "not a regular file"),
    ("survey-fifo", "survey.json", "fifo", "survey.json: not a regular file"),
]


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """One study: P001 a good session, every other participant a copy of it with one damaged file;
    returns (root, {case name: (participant, file, expected words)})."""
    root = tmp_path_factory.mktemp("sessions")
    assert deri("session", "new", "--study", "pilot", "--root", root, stdin="y\n").returncode == 0
    good = root / "pilot" / "P001"
    run = deri("run", "--fake", "--episodes", "2", "--policy", "tda", "--max-steps", "1", "--session", good,
               stdin=SURVEY_ANSWERS, timeout=600)
    assert run.returncode == 0, run.stderr
    meta = json.loads((good / "session.json").read_text())
    (good / "view.rrd").unlink(missing_ok=True)  # megabytes of live view, copied 30 times, are not what is tested here
    cases = {}
    plan = ([(n, "events.jsonl", w, e) for n, w, e in EVENT_CASES] + [(n, "session.json", w, e) for n, w, e in META_CASES]
            + [(n, "survey.json", w, e) for n, w, e in SURVEY_CASES] + SPECIAL_CASES)
    for number, (name, file, what, expected) in enumerate(plan, start=2):
        participant = f"P{number:03d}"
        folder = root / "pilot" / participant
        shutil.copytree(good, folder)
        (folder / "session.json").write_text(json.dumps({**meta, "participant": participant}))
        path = folder / file
        path.unlink()
        if what == "dev-zero":
            path.symlink_to("/dev/zero")
        elif what == "fifo":
            os.mkfifo(path)
        elif what == "sparse":
            with open(path, "wb") as f:
                f.truncate(300 << 20)
        elif callable(what):
            path.write_text(what({**meta, "participant": participant}))
        elif isinstance(what, bytes):
            path.write_bytes((good / file).read_bytes() + what)
        elif file == "events.jsonl":  # a bad line after the good ones
            path.write_text((good / file).read_text() + what)
        else:
            path.write_text(what)
        cases[name] = (participant, file, expected)
    return root, cases


def one_line_or_none(result) -> str | None:
    assert "Traceback" not in result.stderr + result.stdout, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) <= 1, result.stderr
    return lines[0] if lines else None


ALL = [c[0] for c in EVENT_CASES + META_CASES + SURVEY_CASES + SPECIAL_CASES]


@pytest.mark.parametrize("name", ALL)
def test_show_names_a_bad_file_in_one_line_and_shows_the_rest(study, name):
    root, cases = study
    participant, file, expected = cases[name]
    show = deri("session", "show", "--study", "pilot", "--participant", participant, "--root", root)
    error = one_line_or_none(show)
    if file == "session.json":  # the session's identity and consent: nothing is shown without them
        assert show.returncode == 1 and error is not None and expected in error and "session.json" in error
        return
    assert show.returncode == 0 and error is None, show.stderr
    if name not in {c[0] for c in SPECIAL_CASES}:
        assert "│    0 │" in show.stdout and "│    1 │" in show.stdout  # the good episodes still shown
    if expected is not None:
        assert expected in show.stdout, show.stdout
    if file == "events.jsonl":
        assert "│    9 │" not in show.stdout  # no episode of a line that was refused


def test_list_shows_every_session_one_bad_one_as_one_flagged_row(study):
    root, cases = study
    result = deri("session", "list", "--root", root)
    assert result.returncode == 0 and one_line_or_none(result) is None
    rows = [line for line in result.stdout.splitlines() if line.startswith("│ pilot")]
    assert len(rows) == len(cases) + 1
    assert "run complete" in next(r for r in rows if "P001" in r) or "complete" in rows[0]
    for name, (participant, file, expected) in cases.items():
        row = next(r for r in rows if f"│ {participant} " in r)
        if file == "session.json":
            assert "session.json:" in row, (name, row)
        elif file == "events.jsonl":
            assert "bad line" in row or "events.jsonl" in row, (name, row)
        elif expected is not None:
            assert "survey.json:" in row, (name, row)


def test_export_leaves_a_bad_session_out_of_the_csv_and_names_it(study, tmp_path):
    root, cases = study
    result = deri("session", "export", "--study", "pilot", "--root", root, "--out", tmp_path)
    assert result.returncode == 0 and one_line_or_none(result) is None, result.stderr
    rows = list(csv.DictReader(open(tmp_path / "pilot_episodes.csv")))
    assert {"P001"} <= {r["participant"] for r in rows}
    assert not [r for r in rows if r["episode_seed"] == "9"]  # no refused episode line is counted
    for name, (participant, file, expected) in cases.items():
        if file == "session.json":
            assert participant not in {r["participant"] for r in rows}
            assert f"{participant}: session.json:" in result.stdout, name
    assert "not archived" in result.stdout  # the /dev/zero link, the FIFOs and the sparse file
    report = (tmp_path / "pilot_report.md").read_text()
    assert "Not counted, or counted in part" in report


def test_export_into_the_study_folder_is_refused(study):
    root, _ = study
    result = deri("session", "export", "--study", "pilot", "--root", root, "--out", root / "pilot" / "P001")
    assert result.returncode == 1 and "inside the study's folder" in one_line_or_none(result)


def test_resume_of_a_session_with_bad_seeds_is_one_line(study):
    root, cases = study
    participant, _, _ = cases["meta-seeds-string"]
    result = deri("session", "resume", "--study", "pilot", "--participant", participant, "--root", root,
                  "--no-survey")
    assert result.returncode == 1 and "'seeds' is 'abc'" in one_line_or_none(result)


def test_a_list_root_that_is_a_file_is_one_line(tmp_path):
    (tmp_path / "file").write_text("x")
    result = deri("session", "list", "--root", tmp_path / "file")
    assert result.returncode == 1 and "is not a folder" in one_line_or_none(result)


def test_reading_a_huge_log_line_holds_at_most_about_a_line_in_memory(tmp_path):
    """A 64 MiB line without a newline, and a 300 MiB sparse log: read in bounded pieces."""
    import tracemalloc

    from app.recording.event_log import read_events

    huge = tmp_path / "huge.jsonl"
    with open(huge, "wb") as f:
        f.write(b'{"type": "step"}\n' + b"[" * (64 << 20))
    sparse = tmp_path / "sparse.jsonl"
    with open(sparse, "wb") as f:
        f.truncate(300 << 20)
    tracemalloc.start()
    try:
        events, bad = read_events(huge)
        assert len(events) == 1 and bad == [(2, "longer than the 1048576 bytes a line may have")]
        assert read_events(sparse) == ([], [(0, f"{300 << 20} bytes, more than the {256 << 20} accepted")])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 8 << 20, peak
