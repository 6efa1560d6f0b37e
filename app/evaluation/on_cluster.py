"""Evaluation episodes as Ray tasks (`deri eval --cluster`, `deri sweep --cluster`).

An episode runs on a worker exactly as in a `--workers` process (`run_job`, the same seed and
configuration), into a scratch folder of its own; its files (record, event log, plot) come back as bytes
and are written here, the record last, so that a run cut short resumes from the records it finished.
The checkpoints of the learned methods travel once per node through the object store.
"""

from __future__ import annotations

import shutil
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

from app.core.cluster import Cluster, SharedFolder, materialise
from app.evaluation.evaluate import EpisodeJob, run_job
from app.policy.registry import get_method
from app.recording.event_log import write_bytes_atomically, write_json


def run_episode_task(job: EpisodeJob, models: SharedFolder | None) -> dict:
    """On a worker: the episode's record and the files it wrote ({name: bytes})."""
    scratch = Path(tempfile.mkdtemp(prefix="deri-episode-"))
    try:
        models_dir = str(materialise(models)) if models is not None else job.models_dir
        record = run_job(replace(job, folder=str(scratch), models_dir=models_dir))
        files = {p.name: p.read_bytes() for p in sorted(scratch.iterdir()) if p.is_file()}
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    return {"record": record, "files": files}


def run_episodes_on(cluster: Cluster, jobs: list[EpisodeJob], done: Callable[[dict], None]) -> None:
    """Run the jobs on the cluster; write each episode's files into its folder and pass its record on."""
    models = {job.models_dir for job in jobs if get_method(job.method).learned}
    shared = {folder: cluster.share_folder(Path(folder)) for folder in sorted(models)}
    arguments = [(job, shared.get(job.models_dir)) for job in jobs]
    for position, result, node in cluster.run(run_episode_task, arguments):
        folder = Path(jobs[position].folder)
        record = {**result["record"], "node": node}
        name = f"episode_{record['seed']:05d}.json"
        for file_name, data in result["files"].items():
            if file_name != name:
                write_bytes_atomically(folder / file_name, data)
        write_json(folder / name, record)  # last: a record on disk means its episode is complete
        done(record)



def cluster_metadata(cluster: Cluster, records: Iterable[dict]) -> dict:
    """What eval.json and sweep.json say of the cluster: its address, nodes, CPUs and this run's tasks per
    node, the episodes per node of every record (earlier runs' too), and the workers' versions."""
    per_node = Counter(r["node"] for r in records if r.get("node"))
    return {"cluster": {**cluster.metadata(), "episodes_per_node": dict(sorted(per_node.items()))},
            "provenance": cluster.provenance()}
