"""Benchmark: what `--cluster` costs next to `--workers` on one machine, and what a second Ray CPU gains.

1. Start-up: a local Ray instance with the code shipped and every node probed (app/core/cluster.py),
   against a spawned process pool of as many workers (what `--workers` starts).
2. Overhead per task: --tasks empty tasks that return --payload-kb of bytes (a datagen shard of
   100 instances is about 350 kB, an episode's record, log and plot about 100 kB), through
   Cluster.run and through the pool, after a warm-up round; the least wall time per task over
   --rounds rounds, at 2 CPUs.
3. Speed-up: --shards real datagen shards (--instances-per-shard each) through --workers 2, then on
   a local Ray instance of 1 CPU and of 2 CPUs; the same bytes every time (checked).

Ray must stay on loopback here (docs/cluster.md); run it inside a network namespace, as root:
`unshare -n sh -c 'ip link set lo up; MUJOCO_GL=egl .venv/bin/python benchmarks/cluster_overhead.py'`.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from rich.console import Console
from rich.table import Table


def payload(kb: int) -> bytes:
    return bytes(kb * 1024)


def per_task_s(run, tasks: int, kb: int, rounds: int) -> float:
    """The least wall time per task over `rounds` (the least disturbed by the machine's other load)."""
    run([kb] * 4)  # warm-up: every worker started and imported
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        results = run([kb] * tasks)
        times.append((time.perf_counter() - start) / tasks)
        assert len(results) == tasks and all(len(r) == kb * 1024 for r in results)
    return min(times)


def shard_hashes(folder: Path) -> dict[str, str]:
    import hashlib

    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((folder / "shards").glob("*.npz"))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=200)
    parser.add_argument("--payload-kb", type=int, default=400)
    parser.add_argument("--shards", type=int, default=4)
    parser.add_argument("--instances-per-shard", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3, help="rounds of the per-task measure (the least counts)")
    args = parser.parse_args()
    console = Console()

    from app.core.cluster import connect
    from app.learning.datagen.config import GenerationConfig
    from app.learning.datagen.generate import generate

    rows = []
    start = time.perf_counter()
    pool = ProcessPoolExecutor(max_workers=2, mp_context=multiprocessing.get_context("spawn"))
    pool_run = lambda kbs: list(pool.map(payload, kbs))
    pool_run([1, 1])
    rows.append(("start-up, 2 workers", "process pool (--workers 2)", time.perf_counter() - start))
    start = time.perf_counter()
    with connect("local", 2) as cluster:
        rows.append(("start-up, 2 workers", "local Ray, code shipped, nodes probed", time.perf_counter() - start))
        ray_run = lambda kbs: [r for _, r, _ in sorted(cluster.run(payload, [(kb,) for kb in kbs]))]
        for kb in (0, args.payload_kb):
            rows.append((f"per task, {kb} kB back", "process pool", per_task_s(pool_run, args.tasks, kb, args.rounds)))
            rows.append((f"per task, {kb} kB back", "Ray", per_task_s(ray_run, args.tasks, kb, args.rounds)))
    pool.shutdown()

    config = GenerationConfig(seed=3, shard_size=args.instances_per_shard)
    instances = args.shards * args.instances_per_shard
    walls, hashes = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        report = generate(Path(tmp) / "workers2", instances, config, workers=2, console=Console(quiet=True))
        hashes["workers"] = shard_hashes(Path(tmp) / "workers2")
        rows.append((f"datagen, {args.shards} shards of {args.instances_per_shard}", "process pool (--workers 2)",
                     report.wall_seconds))
        for cpus in (1, 2):
            out = Path(tmp) / f"cpus{cpus}"
            with connect("local", cpus) as cluster:
                report = generate(out, instances, config, console=Console(quiet=True), cluster=cluster)
            walls[cpus], hashes[cpus] = report.wall_seconds, shard_hashes(out)
            rows.append((f"datagen, {args.shards} shards of {args.instances_per_shard}", f"local Ray, {cpus} CPU(s)",
                         report.wall_seconds))
    assert hashes[1] == hashes[2] == hashes["workers"], "the shards differ between the runs"

    table = Table(title="--cluster against --workers on this machine")
    for column in ("what", "path", "seconds"):
        table.add_column(column)
    for what, path, seconds in rows:
        table.add_row(what, path, f"{seconds * 1000:.2f} ms" if seconds < 1 else f"{seconds:.1f} s")
    console.print(table)
    console.print(f"speed-up from 1 to 2 local Ray CPUs: {walls[1] / walls[2]:.2f}x "
                  f"(shards identical: {hashes[1] == hashes[2]}); load average {os.getloadavg()[0]:.1f} on "
                  f"{os.cpu_count()} cores (figures from a loaded machine are noise)")


if __name__ == "__main__":
    main()
