"""`deri datagen`: the simulated grasp-pull dataset of the paper (Section III-G), in shards, resumable.

This run makes the shards it owns (all of them, or every K-th from I with --shard I --num-shards K)
that the folder's manifest does not already list, in one MuJoCo per worker process, and records
each in the manifest as soon as it is written. Stopped for any reason, the same command continues
where it stopped; a larger --instances extends the dataset. Shards of one config from several
machines merge with `deri datagen merge`.
"""

from __future__ import annotations

import multiprocessing
import queue
import time
from collections import Counter
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import (
    BarColumn, MofNCompleteColumn, Progress, ProgressColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn,
)
from rich.text import Text

from app.learning.datagen.config import GenerationConfig
from app.learning.datagen.store import (
    MANIFEST, SHARDS, add_shard, file_sha256, new_manifest, read_manifest, write_manifest,
)
from app.core.errors import UserError, worker_died


@dataclass(frozen=True)
class RunReport:
    generated_instances: int
    generated_shards: int
    skipped_shards: int
    wall_seconds: float
    manifest: dict

    @property
    def rate(self) -> float:
        return self.generated_instances / self.wall_seconds if self.wall_seconds > 0 else 0.0


class RateColumn(ProgressColumn):
    def render(self, task) -> Text:
        speed = task.finished_speed or task.speed
        return Text("-- inst/s" if speed is None else f"{speed:.2f} inst/s", style="progress.data.speed")


def _check_same_config(out: Path, manifest: dict, config: GenerationConfig) -> None:
    if manifest["config_hash"] == config.hash():
        return
    old, new = manifest["config"], config.describe()
    differ = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
    raise UserError(f"{out / MANIFEST}: made with other options (config hash {manifest['config_hash']}, these "
                    f"give {config.hash()}; differing: {', '.join(differ) or 'code constants'}); use another --out "
                    "or the options it was made with")


def plan(out: Path, manifest: dict, config: GenerationConfig, instances: int, shard: int, num_shards: int,
         console: Console) -> tuple[list[tuple[int, int]], int]:
    """(shard index, instances) still to make by this run, and how many of its shards are already done.

    A listed shard whose file is missing or no longer matches its sha256 is made again (it is
    deterministic), with a notice; so is a shorter last shard when --instances grew."""
    listed = {e["index"]: e for e in manifest["shards"]}
    todo, done = [], 0
    for index in range(shard, config.shard_count(instances), num_shards):
        wanted = config.shard_instances(index, instances)
        entry = listed.get(index)
        if entry is not None and entry["instances"] >= wanted:
            path = out / entry["file"]
            if path.is_file() and file_sha256(path) == entry["sha256"]:
                done += 1
                continue
            console.print(f"[yellow]{path}: missing or corrupt (sha256 differs from the manifest); making it again")
        todo.append((index, wanted))
    return todo, done


# Worker processes: each one imports MuJoCo once and keeps making shards; progress comes back per
# instance through a queue so the bar moves smoothly.
_progress_queue = None


def _init_worker(progress_queue) -> None:
    global _progress_queue
    _progress_queue = progress_queue
    import cv2

    cv2.setNumThreads(1)  # one core per worker: threads of their own would only contend


def _make_shard(config: GenerationConfig, index: int, instances: int, out: Path) -> dict:
    from app.learning.datagen.worker import generate_shard

    return generate_shard(config, index, instances, out, on_instance=lambda: _progress_queue.put(1))


def generate(out: Path, instances: int, config: GenerationConfig, workers: int = 1, shard: int = 0,
             num_shards: int = 1, console: Console | None = None, cluster=None) -> RunReport:
    """Make the shards this run owns, in `workers` processes or as tasks of a connected `cluster`
    (app/core/cluster.py, app/learning/datagen/on_cluster.py)."""
    console = console or Console()
    if instances < 1:
        raise UserError(f"--instances must be at least 1, not {instances}")
    if num_shards < 1 or not 0 <= shard < num_shards:
        raise UserError(f"--shard {shard} --num-shards {num_shards}: need 0 <= shard < num-shards")
    if workers < 1:
        raise UserError(f"--workers must be at least 1, not {workers}")
    try:
        (out / SHARDS).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot write to --out {out}: {exc.strerror or exc}") from None
    for stale in (out / SHARDS).glob(".*.tmp-*"):  # a shard a killed run was writing
        stale.unlink(missing_ok=True)
    manifest = read_manifest(out)
    if manifest is None:
        manifest = new_manifest(config, instances)
    else:
        _check_same_config(out, manifest, config)
        manifest["instances_planned"] = max(manifest["instances_planned"], instances)
    todo, done = plan(out, manifest, config, instances, shard, num_shards, console)
    write_manifest(out, manifest)
    total = sum(n for _, n in todo)
    owned = f"shard {shard} of every {num_shards}, " if num_shards > 1 else ""
    console.print(f"[bold]deri datagen[/] {out}: {instances} instances in shards of {config.shard_size} "
                  f"({owned}{done} shard(s) already done, {len(todo)} to make: {total} instances), seed {config.seed}, "
                  f"{cluster.header() if cluster else f'{workers} worker(s)'}, config {config.hash()}")
    if cluster is not None:
        _note_cluster(manifest, cluster)
    start, made = time.perf_counter(), []

    def record(result: dict) -> None:
        add_shard(manifest, result["entry"], result["counts"], result["stats"])
        write_manifest(out, manifest)
        made.append(result["entry"]["instances"])
        if not console.is_terminal:  # a log file gets a line per shard instead of a live bar
            rate = sum(made) / (time.perf_counter() - start)
            left = int((total - sum(made)) / rate)
            eta = f"{left // 3600}:{left // 60 % 60:02d}:{left % 60:02d}"
            console.print(f"{time.strftime('%H:%M:%S')} shard {result['entry']['index']} written: {sum(made)}/{total} "
                          f"instances this run, {rate:.2f} instances/s, ETA {eta}", highlight=False)

    columns = (TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
               RateColumn(), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=console, speed_estimate_period=120.0) as progress:
        task = progress.add_task("instances", total=total)
        try:
            if cluster is not None:
                from app.learning.datagen.on_cluster import make_shards_on

                def record_from(result: dict, node: str) -> None:
                    manifest["cluster"]["shard_nodes"][str(result["entry"]["index"])] = node
                    _note_cluster(manifest, cluster)
                    record(result)

                make_shards_on(cluster, config, out, todo, record_from,
                               lambda n: progress.update(task, completed=max(n, progress.tasks[0].completed)))
            elif workers == 1 or len(todo) <= 1:
                from app.learning.datagen.worker import generate_shard

                for index, n in todo:
                    record(generate_shard(config, index, n, out, on_instance=lambda: progress.advance(task)))
            else:
                _run_pool(config, out, todo, workers, record, lambda k: progress.advance(task, k))
        except KeyboardInterrupt:
            kept = len(manifest["shards"])
            console.print(f"[yellow]interrupted: the {kept} finished shard(s) are kept in {out}; "
                          "run the same command again to continue")
            raise
    return RunReport(total, len(todo), done, time.perf_counter() - start, manifest)


def _note_cluster(manifest: dict, cluster) -> None:
    """Where the shards were made: the cluster, its workers' versions (while no other run added shards)
    and the shards per node, in the manifest's metadata."""
    noted = manifest.setdefault("cluster", {"shard_nodes": {}})
    if not manifest["shards"]:
        manifest["provenance"] = cluster.provenance()
    noted.update({k: v for k, v in cluster.metadata().items() if k != "tasks_per_node"})
    noted["shards_per_node"] = dict(sorted(Counter(noted["shard_nodes"].values()).items()))


def _run_pool(config: GenerationConfig, out: Path, todo: list[tuple[int, int]], workers: int, record,
              advance) -> None:
    # forkserver where there is one: each worker starts from a small, clean process (no inherited GL
    # or thread state); spawn elsewhere. The server imports the heavy modules once for all workers.
    method = "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
    ctx = multiprocessing.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(["app.learning.datagen.worker"])
    progress_queue = ctx.Queue()
    executor = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx,
                                   initializer=_init_worker, initargs=(progress_queue,))
    try:
        pending = {executor.submit(_make_shard, config, index, n, out) for index, n in todo}
        while pending:
            finished, pending = wait(pending, timeout=0.25, return_when=FIRST_COMPLETED)
            advance(_drain(progress_queue))
            for future in finished:
                record(future.result())
        advance(_drain(progress_queue))
    except BrokenProcessPool:
        executor.shutdown(wait=False, cancel_futures=True)
        raise worker_died("datagen") from None
    except BaseException:  # a worker failed, or Ctrl-C: leave the running shards, they are made again
        executor.shutdown(wait=False, cancel_futures=True)
        raise
    executor.shutdown()


def _drain(progress_queue) -> int:
    count = 0
    while True:
        try:
            count += progress_queue.get_nowait()
        except queue.Empty:
            return count

