"""A pool worker killed without a word (SIGKILL, the out-of-memory killer) ends `deri datagen` and
`deri eval --workers 2` with one line and a non-zero exit; what finished stays on disk for the rerun."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1]) == pid:
                    found.append(int(entry.name))
            except (OSError, IndexError, ValueError):
                continue
    return found


def _pool_worker(pid: int) -> int | None:
    """A multiprocessing worker below `pid` (spawn: a child; forkserver: a child of the server)."""
    for child in _children(pid):
        for p in [child, *_children(child)]:
            try:
                cmdline = Path(f"/proc/{p}/cmdline").read_bytes().replace(b"\0", b" ")
            except OSError:
                continue
            if b"spawn_main" in cmdline or (b"forkserver" in cmdline and p != child):
                return p
    return None


def _kill_a_worker_mid_run(args: list[str]) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(DERI + args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    worker = None
    while worker is None and proc.poll() is None and time.monotonic() < deadline:
        worker = _pool_worker(proc.pid)
        time.sleep(0.2)
    assert worker is not None, "no pool worker appeared"
    time.sleep(2.0)  # inside its first task
    os.kill(worker, signal.SIGKILL)
    out, err = proc.communicate(timeout=300)
    return subprocess.CompletedProcess(args, proc.returncode, out, err)


def _one_line(result: subprocess.CompletedProcess) -> str:
    assert result.returncode != 0 and "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    return lines[0]


def test_a_killed_datagen_worker_is_one_line_and_the_rerun_finishes(tmp_path):
    args = ["datagen", "--out", str(tmp_path / "d"), "--instances", "40", "--shard-size", "5", "--seed", "3",
            "--workers", "2"]
    line = _one_line(_kill_a_worker_mid_run(args))
    assert "worker process died" in line and "rerun the same command" in line
    again = subprocess.run(DERI + args, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert len(list((tmp_path / "d" / "shards").glob("*.npz"))) == 8


def test_a_killed_eval_worker_is_one_line_and_keeps_the_finished_episodes(tmp_path):
    out = tmp_path / "e"
    args = ["eval", "--fake", "--task", "goal-reaching", "--methods", "tda", "--episodes", "6", "--seed", "1",
            "--workers", "2", "--no-episode-plots", "--out", str(out)]
    line = _one_line(_kill_a_worker_mid_run(args))
    assert "worker process died" in line and "evaluation" in line
    again = subprocess.run(DERI + args, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr
    assert len(list((out / "episodes" / "tda").glob("episode_*.json"))) == 6
