"""deri eval with the same method listed twice, once without one addition: two rows, two episode
folders, two configurations, resumed each under its own label; a bad entry is one line."""

import json
import os
import subprocess
import sys

import pytest

from app.policy.additions import ADDITIONS


def deri(*args):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", *args], capture_output=True,
                          text=True, env=env, timeout=600, check=False)


def test_two_entries_of_one_method_run_side_by_side_under_their_labels(tmp_path):
    out = tmp_path / "eval"
    args = ("eval", "--fake", "--task", "goal-reaching", "--methods", "deri-igp-gip,deri-igp-gip/-rope-guard",
            "--protocol", "settle", "--episodes", "1", "--seed", "1", "--workers", "2", "--no-episode-plots",
            "--out", str(out))
    result = deri(*args)
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "eval.json").read_text())
    full, dropped = "deri-igp-gip", "deri-igp-gip --without rope-guard"
    assert list(summary["methods"]) == [full, dropped]
    assert summary["methods"][full]["additions"] == list(ADDITIONS)
    assert summary["methods"][dropped]["additions"] == [n for n in ADDITIONS if n != "rope-guard"]
    assert {m["policy"] for m in summary["methods"].values()} == {"deri-igp-gip"}
    assert summary["methods"][dropped]["paired_vs_first"]["against"] == full
    records = [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*/episode_00001.json"))]
    assert sorted(r["method"] for r in records) == [full, dropped]
    assert records[0]["config"] != records[1]["config"]  # each resumes only its own episodes
    assert f"| {dropped} |" in (out / "eval.md").read_text()



def test_a_resumed_plan_reuses_each_entrys_own_episodes_only(tmp_path):
    """Resume, with the code's fingerprint held fixed: others may edit the tree while this runs."""
    from rich.console import Console

    from app.evaluation.evaluate import plan, run_jobs
    from app.policy.registry import parse_methods

    def planned(text):
        return plan("goal-reaching", parse_methods(text), 1, 1, tmp_path, plot_episodes=False, protocol="settle",
                    code="fixed")

    first = planned("deri-igp-gip/-rope-guard,deri-igp-gip/-let-go")
    assert [job.key for job in first.jobs] == ["deri-igp-gip --without rope-guard", "deri-igp-gip --without let-go"]
    assert first.jobs[0].config != first.jobs[1].config and first.jobs[0].folder != first.jobs[1].folder
    run_jobs(first.jobs, 1, {k: [] for k in first.keys}, {k: 1 for k in first.keys}, first.file, Console(quiet=True))
    again = planned("deri-igp-gip/-let-go,deri-igp-gip/-rope-guard,deri-igp-gip")
    assert [job.key for job in again.jobs] == ["deri-igp-gip"]  # the new entry runs; the two listed before resume
    assert {k: list(r) for k, r in again.records.items()} == {"deri-igp-gip --without let-go": [1],
                                                               "deri-igp-gip --without rope-guard": [1],
                                                               "deri-igp-gip": []}
    assert again.summary(1)["methods"]["deri-igp-gip --without let-go"]["additions"] == [
        n for n in ADDITIONS if n != "let-go"]


@pytest.mark.parametrize("methods, extra, says", [
    ("deri-igp-gip/-rope-gard", (), "unknown addition 'rope-gard'"),
    ("tda,tda/-settle", (), "tda takes no switches"),
    ("deri-igp-gip,deri-igp-gip/+settle", ("--protocol", "settle"), "both run 'deri-igp-gip'"),
    ("tda,deri-igp-paper-gip", ("--without", "settle"), "tda takes no --with/--without"),
])
def test_a_bad_entry_is_one_line_and_nothing_is_written(methods, extra, says, tmp_path):
    result = deri("eval", "--fake", "--methods", methods, *extra, "--out", str(tmp_path / "out"))
    assert result.returncode == 1
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()
