"""deri datagen --cluster against a real Ray head on loopback: the same shard bytes as --workers 2, a
resumed run, and a task whose worker process is killed mid-shard retried to the same bytes."""

import hashlib
import json
import shlex

import pytest

from tests.ray_head import HEAD, deri, deri_line, kill_one_worker_line, needs_namespaces, run_with_head

SMALL = ("--instances", "6", "--shard-size", "3", "--seed", "4")  # two shards
HALF = ("--instances", "3", "--shard-size", "3", "--seed", "4")  # the first of them


def shard_hashes(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((folder / "shards").glob("*.npz"))}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    needs_namespaces()
    root = tmp_path_factory.mktemp("cluster-datagen")
    local = deri("datagen", "--out", str(root / "workers"), *SMALL, "--workers", "2")
    assert local.returncode == 0, local.stderr
    q = lambda p: shlex.quote(str(root / p))
    script = "\n".join([
        # made in two runs: the second continues from the first's shard
        f"{deri_line('datagen', '--out', str(root / 'cluster'), *HALF, '--cluster', HEAD)} > {q('first.log')} 2>&1",
        f"{deri_line('datagen', '--out', str(root / 'cluster'), *SMALL, '--cluster', HEAD)} > {q('second.log')} 2>&1",
        # one shard's worker ends with SIGKILL while it makes the shard
        f"{kill_one_worker_line(1.5)} > {q('kill.log')} 2>&1 &",
        f"{deri_line('datagen', '--out', str(root / 'killed'), *SMALL, '--cluster', HEAD)} > {q('killed.log')} 2>&1",
        "echo killed-run-exit=$?", "wait", f"cat {q('kill.log')}",
    ])
    result = run_with_head(script)
    logs = {name: " ".join((root / f"{name}.log").read_text().split()) if (root / f"{name}.log").exists() else ""
            for name in ("first", "second", "killed")}  # the console wraps long lines
    assert result.returncode == 0, (result.stdout, result.stderr, logs)
    return root, result.stdout, logs


def test_cluster_shards_are_the_bytes_of_workers_2_and_a_rerun_continues(datasets):
    root, _, logs = datasets
    assert "a local Ray instance" not in logs["first"] and f"Ray cluster {HEAD}: 1 node(s), 2 CPU(s)" in logs["first"]
    assert "1 shard(s) already done, 1 to make" in logs["second"], logs["second"]
    reference = shard_hashes(root / "workers")
    assert len(reference) == 2
    assert shard_hashes(root / "cluster") == reference
    manifest = json.loads((root / "cluster" / "manifest.json").read_text())
    workers_manifest = json.loads((root / "workers" / "manifest.json").read_text())
    assert [e["sha256"] for e in manifest["shards"]] == [e["sha256"] for e in workers_manifest["shards"]]
    assert manifest["counts"] == workers_manifest["counts"]
    # metadata: where each shard was made, and the workers' versions
    assert sorted(manifest["cluster"]["shard_nodes"]) == ["0", "1"]
    assert sum(manifest["cluster"]["shards_per_node"].values()) == 2
    assert all(node.startswith("127.0.0.1/") for node in manifest["cluster"]["shards_per_node"])
    assert manifest["provenance"]["ran_on"] == "ray cluster" and manifest["provenance"]["ray"]
    assert manifest["provenance"]["libraries"] == workers_manifest["provenance"]["libraries"]


def test_a_worker_killed_mid_shard_is_retried_to_the_same_bytes(datasets):
    root, stdout, logs = datasets
    assert "killed worker" in stdout and "mid-task" in stdout, stdout
    assert "killed-run-exit=0" in stdout, (stdout, logs["killed"])
    assert "Task _run_task failed. There are 3 retries remaining, so the task will be retried" in logs["killed"]
    assert shard_hashes(root / "killed") == shard_hashes(root / "workers")
    manifest = json.loads((root / "killed" / "manifest.json").read_text())
    assert len(manifest["shards"]) == 2 and sum(manifest["cluster"]["shards_per_node"].values()) == 2
