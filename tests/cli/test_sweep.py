"""deri sweep and deri eval --shift as a user meets them: a tiny real sweep through the CLI, its resume,
and every way to get the shift wrong."""

import json
import os
import subprocess
import sys

import pytest

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]


def deri(*args):
    env = dict(os.environ, COLUMNS="200")
    return subprocess.run(DERI + list(args), capture_output=True, text=True, env=env, timeout=900)


def test_a_tiny_sweep_writes_its_table_and_plot_and_resumes(tmp_path):
    out = tmp_path / "sweep"
    args = ("sweep", "--task", "goal-reaching", "--methods", "tda-oracle", "--episodes", "1", "--seed", "1",
            "--shifts", "grasp-miss,depth-noise", "--workers", "1", "--out", str(out))
    result = deri(*args)
    assert result.returncode == 0, result.stderr
    sweep = json.loads((out / "sweep.json").read_text())
    assert [c["label"] for c in sweep["cells"]] == ["nominal", "depth-noise=2", "grasp-miss=0.1"]
    assert sweep["methods"] == ["tda-oracle"]
    for cell in sweep["cells"]:
        m = cell["methods"]["tda-oracle"]
        assert m["episodes_finished"] == 1 and m["successes"] in (0, 1) and m["errors"] == 0
        # each cell is an evaluation of its own, its episode run under its shift
        record = json.loads((out / "cells" / cell["label"] / "episodes" / "tda-oracle" / "episode_00001.json")
                            .read_text())
        assert record["shift"] == ("" if cell["label"] == "nominal" else cell["label"])
        assert record["success"] == bool(m["successes"])
    assert sweep["cells"][0]["methods"]["tda-oracle"]["vs_nominal"] is None
    assert sweep["cells"][1]["methods"]["tda-oracle"]["vs_nominal"]["episodes"] == 1
    assert {d["name"] for d in sweep["shift_definitions"]} >= {"grasp-miss", "lighting", "camera-tilt-deg"}
    table = (out / "sweep.md").read_text()
    assert "| depth-noise=2 |" in table and "| grasp-miss=0.1 |" in table and "![success rate" in table
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / "sweep.png").stat().st_size > 10_000
    assert "grasp-miss=0.1" in result.stdout and "tda-oracle" in result.stdout  # the table at the end

    again = deri(*args)  # every episode is there already: reused, nothing runs again
    assert again.returncode == 0, again.stderr
    assert "3 finished episode(s) reused" in " ".join(again.stdout.split())  # however the terminal wraps it
    assert json.loads((out / "sweep.json").read_text())["cells"] == sweep["cells"]


def test_eval_with_a_shift_runs_every_episode_under_it_and_says_so(tmp_path):
    out = tmp_path / "eval"
    result = deri("eval", "--fake", "--methods", "tda-oracle", "--episodes", "1", "--seed", "1", "--workers", "1",
                  "--no-episode-plots", "--shift", "grasp-miss=0.1,box-mass=2", "--out", str(out))
    assert result.returncode == 0, result.stderr
    summary = json.loads((out / "eval.json").read_text())
    assert summary["shift"] == "box-mass=2,grasp-miss=0.1"  # the catalogue's order, as --shift takes it back
    record = json.loads((out / "episodes" / "tda-oracle" / "episode_00001.json").read_text())
    assert record["shift"] == "box-mass=2,grasp-miss=0.1" and record["reason"] and not record["reason"].startswith("error")
    assert "shift box-mass=2,grasp-miss=0.1" in (out / "eval.md").read_text().splitlines()[0]


@pytest.mark.parametrize("args, message", [
    (("eval", "--shift", "box-mass=2"), "deri: error: --shift changes the fake world: add --fake"),
    (("eval", "--fake", "--shift", "box-weight=2"), "unknown shift 'box-weight'; valid shifts: rope-floor-friction"),
    (("eval", "--fake", "--shift", "box-mass=20"), "box-mass=20 is outside x0.1 to x10; valid shifts:"),
    (("eval", "--fake", "--shift", "grasp-miss=1.5"), "grasp-miss=1.5 is outside 0 to 1; valid shifts:"),
    (("sweep", "--shifts", "box-weight"), "--shifts: unknown shift 'box-weight'; valid shifts: rope-floor-friction"),
])
def test_a_wrong_shift_is_one_line_naming_the_valid_ones(tmp_path, args, message):
    result = deri(*args, "--out", str(tmp_path / "out"))
    assert result.returncode != 0
    assert result.stderr.count("\n") == 1 and message in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "out").exists()  # nothing was written
