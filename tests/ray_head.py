"""A Ray head on loopback for the `--cluster` tests: a bash script in new network and PID namespaces.

Outside a network namespace Ray names its node by the machine's interface address and listens on every
interface (docs/cluster.md); inside `unshare --net` after `ip link set lo up` it has 127.0.0.1 alone.
The PID namespace ends every process the script started (head, raylet, workers) when the script ends,
and lets the script see only its own processes, so it can end one of its Ray workers on purpose.
Needs root (CI runs as root) and util-linux's unshare.
"""

from __future__ import annotations

import os
import secrets
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

HEAD = "127.0.0.1:6379"
BIN = Path(sys.executable).parent


def needs_namespaces() -> None:
    """Skip where new namespaces cannot be made (not root, or no unshare)."""
    if os.geteuid() != 0 or shutil.which("unshare") is None:
        pytest.skip("the Ray tests run inside `unshare --net --pid`, which needs root")


def deri(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    """This checkout's deri, here (outside any namespace)."""
    return subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", *args], check=False,
                          capture_output=True, text=True, env=dict(os.environ, COLUMNS="200", **(env or {})),
                          timeout=900)


def deri_line(*args: str) -> str:
    """A shell command running this checkout's deri with this interpreter."""
    return " ".join(shlex.quote(a) for a in (sys.executable, "-c", "from app.cli.main import main; main()", *args))


def run_with_head(script: str, cpus: int = 2, head_env: dict[str, str] | None = None, head: bool = True,
                  timeout: float = 900) -> subprocess.CompletedProcess:
    """Start a Ray head with `cpus` CPUs on 127.0.0.1 (its environment plus `head_env`; none without
    `head`), then run `script` (bash) beside it; everything ends with the script. The head wants a
    token (Ray's default), which the script's commands get through RAY_AUTH_TOKEN."""
    temp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths must fit in 107 bytes
    extra = " ".join(f"{k}={shlex.quote(v)}" for k, v in (head_env or {}).items())
    start = (f"env {extra} {BIN / 'ray'} start --head --node-ip-address=127.0.0.1 --port=6379 --num-cpus={cpus} "
             f"--include-dashboard=false --disable-usage-stats --temp-dir={temp} >{temp}/head.log 2>&1 "
             f"|| {{ cat {temp}/head.log; exit 97; }}")
    env = dict(os.environ, COLUMNS="200", RAY_AUTH_TOKEN=secrets.token_hex(16), RAY_USAGE_STATS_ENABLED="0",
               MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    try:
        return subprocess.run(["unshare", "--net", "--pid", "--fork", "--mount-proc", "bash", "-c",
                               f"set -u; ip link set lo up; {start if head else ':'}\n{script}"],
                              check=False, capture_output=True, text=True, env=env, timeout=timeout)
    finally:
        shutil.rmtree(temp, ignore_errors=True)


# Python run inside the namespace: wait until a Ray worker is running a task (its process title is
# `ray::_run_task`, app/core/cluster.py) for `after` seconds, then end that process with SIGKILL.
KILL_ONE_WORKER = r"""
import os, signal, sys, time
after = float(sys.argv[1])
seen = {}
deadline = time.monotonic() + 600
while time.monotonic() < deadline:
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            title = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")[0]
        except OSError:
            continue
        if title.startswith(b"ray::_run_task"):
            seen.setdefault(pid, time.monotonic())
            if time.monotonic() - seen[pid] >= after:
                os.kill(int(pid), signal.SIGKILL)
                print(f"killed worker {pid} mid-task", flush=True)
                sys.exit(0)
    time.sleep(0.1)
sys.exit("no Ray worker ran a task")
"""


def kill_one_worker_line(after_s: float) -> str:
    return " ".join(shlex.quote(a) for a in (sys.executable, "-c", KILL_ONE_WORKER, str(after_s)))
