"""`deri report`: rows sorted into the paper's tables and our ablation, paired figures, the document kept."""

import json
import subprocess
import sys

import pytest

from app.reporting.reproduction import BEGIN, END, build_report, load_runs, write_into

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]


def _entry(policy: str, wins: list[bool], first_seed: int = 100) -> dict:
    episodes = [{"seed": first_seed + i, "index": i, "success": w, "shortest_offset": 0.05, "final_offset": 0.06,
                 "steps": 3, "reason": "reached" if w else "step-limit"} for i, w in enumerate(wins)]
    return {"policy": policy, "episodes": episodes, "success_rate": sum(wins) / len(wins),
            "shortest_offset_mean": 0.05, "shortest_offset_std": 0.0, "final_offset_mean": 0.06,
            "final_offset_std": 0.0, "step_cost_mean": 3.0, "step_cost_std": 0.0}


def _run(folder, task: str, methods: dict, protocol: str = "paper", first_seed: int = 100):
    n = len(next(iter(methods.values()))["episodes"])
    folder.mkdir()
    (folder / "eval.json").write_text(json.dumps({
        "task": task, "protocol": protocol, "episodes_requested": n, "first_seed": first_seed,
        "seeds": list(range(first_seed, first_seed + n)), "methods": methods,
        "provenance": {"git_commit": "0123456789abcdef"}}))
    return folder


@pytest.fixture
def runs(tmp_path):
    ten = [True] * 8 + [False] * 2
    goal = _run(tmp_path / "goal", "goal-reaching", {
        "deri-igp-paper-gip": _entry("deri-igp-paper-gip", ten),
        "tda-oracle": _entry("tda-oracle", [True] * 4 + [False] * 6),
        "deri-igp-gip": _entry("deri-igp-gip", [True] * 10),
        "deri-igp-gip --without rope-guard": _entry("deri-igp-gip", [True] * 5 + [False] * 5),
    }, protocol="settle")
    fixed = _run(tmp_path / "fixed", "fixed-position", {
        "deri-igp-paper-gip": _entry("deri-igp-paper-gip", ten, 300),
        "deri-bot": _entry("deri-bot", [True] * 3 + [False] * 7, 300)}, first_seed=300)
    return goal, fixed


def _section(report: str, title: str) -> str:
    return report.split(f"### {title}")[1].split("### ")[0]


def test_rows_go_to_their_tables_with_paired_differences_against_the_first_row(runs):
    report = build_report(load_runs(list(runs)))
    table_i = _section(report, "Table I")
    assert "`deri-igp-paper-gip` | 80% (8/10)" in table_i and "| 86% |" in table_i  # the paper's 86 % beside it
    assert "`tda-oracle` | 40% (4/10)" in table_i and "| -40 (" in table_i  # 4 of its 10 against 8 of 10
    assert "deri-igp-gip`" not in table_i  # ours are not the paper's method
    assert "protocol settle" in table_i and "seeds 100-109" in table_i and "commit 0123456" in table_i
    assert ("deri eval --fake --task goal-reaching --methods deri-igp-paper-gip,tda-oracle --episodes 10 "
            "--seed 100 --protocol settle") in table_i
    ours = _section(report, "Our method")
    assert "| `deri-igp-gip` | 100% (10/10) | 72-100% | - |" in ours  # the first row is what the rest are read against
    [ablation] = [line for line in ours.splitlines() if line.startswith("| `deri-igp-gip --without rope-guard`")]
    assert "50% (5/10)" in ablation and "| -50 (" in ablation  # the addition's effect, pair by pair
    assert "--methods deri-igp-gip,deri-igp-gip/-rope-guard --episodes 10" in ours  # reruns as entries
    table_ii = _section(report, "Table II")
    assert "`deri-bot` | 30% (3/10)" in table_ii and "| 32% |" in table_ii and "seeds 300-309" in table_ii
    assert "Not run in the folders given." in _section(report, "Distant acquisition")


def test_the_paired_difference_counts_only_episodes_both_finished(tmp_path):
    run = _run(tmp_path / "r", "goal-reaching", {
        "deri-igp-paper-gip": _entry("deri-igp-paper-gip", [True, True, False, False]),
        "tda": _entry("tda", [True, True])})  # a run cut short: tda finished two episodes
    report = build_report(load_runs([run]))
    [tda] = [line for line in report.splitlines() if line.startswith("| `tda`")]
    assert "100% (2/2)" in tda and "| +0 (" in tda  # both won seeds 100 and 101


def test_the_report_goes_between_the_documents_lines_and_the_rest_stays(runs, tmp_path):
    doc = tmp_path / "results.md"
    doc.write_text(f"# Results\n\nhand-written history\n\n{BEGIN}\nold report\n{END}\n\n## 9. Later\nmore\n")
    write_into(doc, build_report(load_runs(list(runs))))
    text = doc.read_text()
    assert text.startswith("# Results\n\nhand-written history\n\n" + BEGIN)
    assert "old report" not in text and "`deri-bot` | 30%" in text
    assert text.endswith(END + "\n\n## 9. Later\nmore\n")
    again = text
    write_into(doc, build_report(load_runs(list(runs))))
    assert doc.read_text() == again  # regenerating changes nothing


def _deri(*args):
    return subprocess.run(DERI + [str(a) for a in args], capture_output=True, text=True, timeout=120)


def test_bad_input_is_one_line_and_a_non_zero_exit(runs, tmp_path):
    goal, _ = runs
    empty = tmp_path / "empty"
    empty.mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "eval.json").write_text("{not json")
    no_lines = tmp_path / "plain.md"
    no_lines.write_text("# nothing to replace\n")
    for args, words in [((empty,), "no eval.json"), ((broken,), "not an evaluation summary"),
                        ((goal, "--into", no_lines), "no place for the report")]:
        result = _deri("report", *args)
        assert result.returncode != 0
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        assert len(lines) == 1 and words in lines[0] and "Traceback" not in result.stderr
    assert no_lines.read_text() == "# nothing to replace\n"


def test_the_command_prints_the_report_or_writes_it(runs, tmp_path):
    result = _deri("report", *runs)
    assert result.returncode == 0, result.stderr
    assert "### Table I" in result.stdout and "`deri-bot` | 30% (3/10)" in result.stdout
    out = tmp_path / "report.md"
    assert _deri("report", *runs, "--out", out).returncode == 0
    assert out.read_text() == result.stdout
