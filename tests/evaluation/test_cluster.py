"""deri eval --cluster against a real Ray head on loopback: the same episodes as --workers 2, resumed
from its records; and the one-line refusals (no head there, a node's versions differ, no Ray here)."""

import json
import shlex
import subprocess
import sys

import pytest

from tests.ray_head import HEAD, deri, deri_line, needs_namespaces, run_with_head

# One episode of a baseline, one of the paper's learned method (its checkpoints travel to the node) and one
# of ours with and without the rope guard (two entries of one method, each under its label); seed 1's
# episodes end within a few steps (tests/evaluation/test_eval.py).
EVAL = ("eval", "--fake", "--task", "goal-reaching", "--methods",
        "tda,deri-igp-paper-gip,deri-igp-gip,deri-igp-gip/-rope-guard", "--episodes", "1", "--seed", "1")
NAMES = ["tda", "deri-igp-paper-gip", "deri-igp-gip", "deri-igp-gip --without rope-guard"]
FOLDERS = ["tda", "deri-igp-paper-gip", "deri-igp-gip", "deri-igp-gip_without-rope-guard"]
# The reality-gap sweep's nominal cell and the two box-mass cells, one baseline episode each.
SWEEP = ("sweep", "--methods", "tda", "--episodes", "1", "--seed", "1", "--shifts", "box-mass")


def one_error_line(stderr: str) -> str:
    """The one line deri ends with; Ray's own start-up warnings in a network namespace aside."""
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.startswith("deri:")]
    assert len(lines) == 1, stderr
    return lines[0]


@pytest.fixture(scope="module")
def evaluations(tmp_path_factory):
    needs_namespaces()
    root = tmp_path_factory.mktemp("cluster-eval")
    for args, folder in ((EVAL, "workers"), (SWEEP, "sweep-workers")):
        local = deri(*args, "--workers", "2", "--out", str(root / folder))
        assert local.returncode == 0, local.stderr
    on_cluster = deri_line(*EVAL, "--cluster", HEAD, "--out", str(root / "cluster"))
    log = lambda name: shlex.quote(str(root / name))
    script = "\n".join([f"{on_cluster} > {log('first.log')} 2>&1 || exit 11",
                        f"{on_cluster} > {log('again.log')} 2>&1 || exit 12",  # everything finished: reused
                        f"{deri_line(*SWEEP, '--cluster', HEAD, '--out', str(root / 'sweep-cluster'))} "
                        f"> {log('sweep.log')} 2>&1 || exit 13"])
    result = run_with_head(script)
    logs = {n: " ".join((root / f"{n}.log").read_text().split()) for n in ("first", "again", "sweep")
            if (root / f"{n}.log").exists()}  # the console wraps long lines
    assert result.returncode == 0, (result.stderr, logs)
    return root, logs


def test_eval_on_a_ray_head_has_the_episodes_of_workers_2(evaluations):
    root, logs = evaluations
    assert f"Ray cluster {HEAD}: 1 node(s), 2 CPU(s)" in logs["first"]
    cluster = json.loads((root / "cluster" / "eval.json").read_text())
    workers = json.loads((root / "workers" / "eval.json").read_text())
    assert list(cluster["methods"]) == list(workers["methods"]) == NAMES
    for name, method in workers["methods"].items():
        assert cluster["methods"][name]["success_rate"] == method["success_rate"]
        assert cluster["methods"][name]["episodes"] == method["episodes"]  # seed, success, offsets, steps, reason
        assert method["episodes"] and method["errors"] == 0
    # metadata: the tasks per node, the workers' versions, and the episode files written here
    assert sum(cluster["cluster"]["episodes_per_node"].values()) == len(NAMES)
    assert all(node.startswith("127.0.0.1/") for node in cluster["cluster"]["episodes_per_node"])
    assert cluster["cluster"]["tasks_per_node"] == {}  # the rerun ran none
    assert cluster["provenance"]["ran_on"] == "ray cluster"
    assert cluster["provenance"]["libraries"] == workers["provenance"]["libraries"]
    for label, name in zip(NAMES, FOLDERS):
        folder = root / "cluster" / "episodes" / name
        record = json.loads((folder / "episode_00001.json").read_text())
        assert record["node"].startswith("127.0.0.1/") and record["method"] == label
        assert (folder / "episode_00001.png").read_bytes().startswith(b"\x89PNG")
        ours = [json.loads(line)["type"] for line in (folder / "events_00001.jsonl").open()]
        log = root / "workers" / "episodes" / name / "events_00001.jsonl"
        theirs = [json.loads(line)["type"] for line in log.open()]
        assert ours == theirs and "step" in ours


def test_a_rerun_on_the_cluster_reuses_the_finished_episodes(evaluations):
    root, logs = evaluations
    assert f"{len(NAMES)} finished episode(s) reused" in logs["again"], logs["again"]
    assert json.loads((root / "cluster" / "eval.json").read_text())["methods"]["tda"]["episodes_finished"] == 1


def test_sweep_on_a_ray_head_has_the_cells_of_workers_2(evaluations):
    root, logs = evaluations
    assert f"Ray cluster {HEAD}: 1 node(s), 2 CPU(s)" in logs["sweep"]
    cluster = json.loads((root / "sweep-cluster" / "sweep.json").read_text())
    workers = json.loads((root / "sweep-workers" / "sweep.json").read_text())
    assert len(workers["cells"]) == 3
    assert [c["shift"] for c in cluster["cells"]] == [c["shift"] for c in workers["cells"]]
    assert [c["methods"] for c in cluster["cells"]] == [c["methods"] for c in workers["cells"]]
    assert sum(cluster["cluster"]["tasks_per_node"].values()) == 3
    assert sum(cluster["cluster"]["episodes_per_node"].values()) == 3
    for cell in (root / "sweep-workers" / "cells").iterdir():
        ours = json.loads((root / "sweep-cluster" / "cells" / cell.name / "eval.json").read_text())
        theirs = json.loads((cell / "eval.json").read_text())
        assert ours["methods"]["tda"]["episodes"] == theirs["methods"]["tda"]["episodes"]


def test_a_node_with_another_library_version_is_named_in_one_line(tmp_path):
    needs_namespaces()
    # The head's workers find onnxruntime 0.0.1 first on their path, as on a node that installed another one.
    shadow = tmp_path / "shadow" / "onnxruntime-0.0.1.dist-info"
    shadow.mkdir(parents=True)
    (shadow / "METADATA").write_text("Metadata-Version: 2.1\nName: onnxruntime\nVersion: 0.0.1\n")
    script = f"{deri_line(*EVAL, '--cluster', HEAD, '--out', str(tmp_path / 'out'))}; echo exit=$? >&2"
    result = run_with_head(script, head_env={"PYTHONPATH": str(tmp_path / "shadow")})
    assert "exit=1" in result.stderr, result.stderr
    line = one_error_line(result.stderr)
    assert f"--cluster {HEAD}: node 127.0.0.1/" in line and "onnxruntime 0.0.1 (here " in line, line
    assert not (tmp_path / "out" / "eval.json").exists()


def test_an_address_where_no_head_answers_is_one_line(tmp_path):
    needs_namespaces()
    # nothing at 6379; a web server, not a Ray head, at 6380
    web = shlex.join([sys.executable, "-m", "http.server", "6380", "--bind", "127.0.0.1"])
    script = "\n".join([
        f"{deri_line(*EVAL, '--cluster', HEAD, '--out', str(tmp_path / 'out'))} 2> {tmp_path / 'none.err'}",
        "echo none-exit=$?",
        f"{web} > /dev/null 2>&1 &",
        f"{sys.executable} -c 'import socket, time; [time.sleep(0.2) for _ in range(100) "
        f"if socket.socket().connect_ex((\"127.0.0.1\", 6380))]'",
        f"{deri_line(*EVAL, '--cluster', '127.0.0.1:6380', '--out', str(tmp_path / 'out'))} 2> {tmp_path / 'web.err'}",
        "echo web-exit=$?"])
    result = run_with_head(script, head=False, timeout=300)
    assert "none-exit=1" in result.stdout and "web-exit=1" in result.stdout, (result.stdout, result.stderr)
    line = one_error_line((tmp_path / "none.err").read_text())
    assert line.startswith(f"deri: error: --cluster {HEAD}: no Ray head answers there (Connection refused)"), line
    line = one_error_line((tmp_path / "web.err").read_text())
    assert line.startswith("deri: error: --cluster 127.0.0.1:6380: no Ray head answers there (something listens "
                           "there but does not answer as a Ray head)"), line
    assert not (tmp_path / "out" / "eval.json").exists()


def test_without_ray_installed_cluster_says_how_to_install_it(tmp_path):
    code = ("import sys; sys.modules['ray'] = None  # as where Ray is not installed\n"
            "from app.cli.main import main; main()")
    result = subprocess.run([sys.executable, "-c", code, *EVAL, "--cluster", HEAD, "--out", str(tmp_path / "out")],
                            check=False, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stderr
    assert one_error_line(result.stderr) == \
        "deri: error: --cluster needs Ray, which is not installed here: pip install 'deri[cluster]'"
