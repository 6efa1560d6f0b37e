"""Datagen shards as Ray tasks (`deri datagen --cluster`).

A shard depends only on the dataset's seed, its index and the configuration, so a worker anywhere makes
the same bytes as a `--workers` process. It writes the shard into a scratch folder of its own and sends
the file back; this machine checks it against the worker's sha256 and writes it into the dataset, where
the manifest records it as `--workers` does, shard by shard, so a cut-short run resumes.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from app.core.cluster import Cluster
from app.learning.datagen.config import GenerationConfig
from app.learning.datagen.store import write_shard_file


def make_shard_task(config: GenerationConfig, index: int, instances: int, tally=None) -> dict:
    """On a worker: the shard's manifest entry, counts and stats, with its file's bytes under "data";
    each instance is counted in `tally` (Cluster.tally) for the progress bar."""
    import cv2

    from app.learning.datagen.worker import generate_shard

    cv2.setNumThreads(1)  # one core per task, as in a --workers process
    scratch = Path(tempfile.mkdtemp(prefix="deri-shard-"))
    try:
        count = (lambda: None) if tally is None else (lambda: tally.add.remote(index))
        if tally is not None:
            tally.restart.remote(index)  # a retried shard counts from 0 again
        result = generate_shard(config, index, instances, scratch, on_instance=count)
        return {**result, "data": (scratch / result["entry"]["file"]).read_bytes()}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def make_shards_on(cluster: Cluster, config: GenerationConfig, out: Path, todo: list[tuple[int, int]],
                   record: Callable[[dict, str], None], progress: Callable[[int], None]) -> None:
    """Make the shards of `todo` on the cluster; write each one and pass its result and node to `record`;
    `progress(n)` gets the instances made so far by this run, finished shards and those under way."""
    import ray

    tally, finished = cluster.tally(), {}

    def report() -> None:
        read = tally.read.remote()
        ready, _ = ray.wait([read], timeout=0.2)
        if ready:  # else the next call asks again: the bar never holds the shards up
            under_way = ray.get(read)
            progress(sum(finished.values()) + sum(n for i, n in under_way.items() if i not in finished))

    for _, result, node in cluster.run(make_shard_task, [(config, index, n, tally) for index, n in todo], report):
        write_shard_file(out, result["entry"], result.pop("data"))
        finished[result["entry"]["index"]] = result["entry"]["instances"]
        record(result, node)
        progress(sum(finished.values()))
