"""`deri eval`: methods side by side on the same episodes of a task, as in the paper's Tables I and II.

Episode i of a task has seed `seed + i` for every method, so every method meets the same boxes, ropes,
agents and targets. Episodes run in worker processes (spawned: MuJoCo and torch do not survive a
fork); each finished episode is written to `episodes/<entry>/episode_<seed>.json` (the --methods
entry's label, e.g. `deri-igp-gip_without-rope-guard`) at once, and a
later run with the same task, settings, checkpoints, code and shift reuses those files, so a
cut-short evaluation resumes. A reality-gap shift (`--shift`, defined in sim_fakes/shifts.py) applies
to every episode; `deri sweep` (app/evaluation/sweep.py) plans one evaluation per shift and runs them
in one pool.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from app.core.files import file_sha256
from app.core.errors import UserError, worker_died
from app.recording.event_log import EventLog, write_json
from app.reporting.metrics import summarise_episodes
from app.policy.registry import DEFAULT_MODELS, Entry, Method, get_method, resolve_entries
from app.recording.session import MAX_EPISODES, content_hash
from app.core.settings import Settings
from app.evaluation.tasks import Task, get_task
from app.core.provenance import provenance
from app.reporting.statistics import add_intervals

EPISODE_KEYS = ("seed", "index", "success", "shortest_offset", "final_offset", "steps", "reason")


@dataclass(frozen=True)
class EpisodeJob:
    method: str
    task: str
    index: int  # the episode's place in the series (distant-acquisition: the box's distance)
    seed: int
    folder: str  # this method's episode folder
    config: str  # hash of what decides the outcome: task, settings, method
    models_dir: str
    plot: bool
    settings: Settings  # the task's, with the run's options (the sample variance, the protocol)
    additions: tuple[str, ...] = ()  # a learned method's additions (app/policy/additions.py)
    key: str = ""  # what the method is recorded under: its name with its switches ("deri-igp-gip --without settle")
    shift: tuple[tuple[str, float], ...] = ()  # the reality-gap shift of every episode (sim_fakes/shifts.py)
    shift_label: str = ""  # the shift as --shift writes it; "" for none


def episode_seeds(first_seed: int, episodes: int) -> list[tuple[int, int]]:
    """(index, seed) of every episode: the same list for every method."""
    return [(i, first_seed + i) for i in range(episodes)]


# The code an episode's outcome depends on: the application and the fake world.
CODE_ROOT = Path(__file__).resolve().parents[2]
CODE_FOLDERS = ("app", "sim_fakes", "calibration")


def config_hash(task: Task, settings: Settings, method: Method, models_dir: Path, code: str | None = None,
                additions: frozenset[str] = frozenset(), shift: tuple[tuple[str, float], ...] = ()) -> str:
    return content_hash({"task": asdict(task), "settings": asdict(settings), "method": method.name,
                         "additions": sorted(additions), "shift": [list(pair) for pair in shift],
                         "models": models_fingerprint(method.models(models_dir)) if method.learned else None,
                         "code": code if code is not None else code_fingerprint()})


def code_fingerprint(root: Path = CODE_ROOT) -> str:
    """The sources' contents: episodes a changed policy or world ran before are not resumed as if
    today's code had run them (edit a rule, rerun into the same folder: the episodes run again)."""
    files = sorted(p for folder in CODE_FOLDERS for p in (root / folder).rglob("*.py"))
    return content_hash({str(p.relative_to(root)): file_sha256(p) for p in files})


def models_fingerprint(models_dir: Path) -> dict[str, str]:
    """The checkpoints' contents, not the folder's name: retrained models in the same folder must not
    resume from episodes the old ones ran."""
    return {p.name: file_sha256(p) for p in sorted(Path(models_dir).glob("*.pt"))}


# --- in a worker process -------------------------------------------------------------------------------

_policies: dict[str, object] = {}  # per worker: each method's policy, built once (learned ones load nets)


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core per worker: W workers share W cores


def run_job(job: EpisodeJob) -> dict:
    """Run one episode and write its record; an error inside the episode is recorded, not raised,
    so that one bad episode (a runtime Fault among them) does not stop the evaluation; a UserError, a
    setup problem, is raised."""
    from app.control.episode import run_episode
    from app.reporting.episode_plot import plot_episode
    from app.rig.rig import RigRequest
    from app.rig.devices import open_episode

    task, method = get_task(job.task), get_method(job.method)
    settings = job.settings
    key = job.key or job.method
    if key not in _policies:
        _policies[key] = method.policy(settings, Path(job.models_dir),
                                       frozenset(job.additions) if method.learned else None)
    folder = Path(job.folder)
    request = RigRequest(fake=True, n_agents=task.n_agents, task=task.name, episode_index=job.index,
                         rope_attached=method.rope_attached, shift=job.shift)
    start = time.monotonic()
    record = {"method": key, "task": job.task, "index": job.index, "seed": job.seed, "config": job.config,
              "shift": job.shift_label}
    events = folder / f"events_{job.seed:05d}.jsonl"
    events.unlink(missing_ok=True)  # an episode cut short before starts afresh
    try:
        with EventLog(events) as log, open_episode(request, settings, job.seed) as rig:
            result = run_episode(rig, _policies[key], settings, job.seed, log,
                                 box_may_be_unseen=task.box_may_be_unseen)
        record.update(success=result.success, shortest_offset=result.shortest_offset,
                      final_offset=result.final_offset, steps=result.steps, reason=result.reason)
        if job.plot:
            reach = settings.workspace.horizontal_reach(settings.grasp_height)
            plot_episode(result, reach, settings.stop_distance, settings.success_distance,
                         folder / f"episode_{job.seed:05d}.png")
    except UserError:
        raise
    except Exception as exc:  # noqa: BLE001 - recorded as a failed episode with its cause
        record.update(success=False, shortest_offset=math.nan, final_offset=math.nan, steps=0,
                      reason=f"error: {type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    record["wall_s"] = time.monotonic() - start
    write_json(folder / f"episode_{job.seed:05d}.json", record)
    return record


# --- in the main process -------------------------------------------------------------------------------

def _finished(folder: Path, seed: int, config: str) -> dict | None:
    """A record of this episode from an earlier run with the same configuration, if there is one."""
    path = folder / f"episode_{seed:05d}.json"
    if not path.exists():
        return None
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if record.get("config") == config else None


@dataclass
class Plan:
    """One evaluation before it runs: its episodes, the ones finished earlier and the jobs left."""

    task: Task
    methods: list[Method]  # one per --methods entry: the same method may be listed with other switches
    settings: Settings
    seeds: list[tuple[int, int]]
    first_seed: int
    keys: list[str]  # what each entry is recorded under (Method.label), in the order of `methods`
    additions: dict[str, frozenset[str]]  # key -> the additions it runs
    protocol: str
    shift: tuple[tuple[str, float], ...] = ()
    shift_label: str = ""
    records: dict[str, dict[int, dict]] = field(default_factory=dict)  # key -> seed -> record
    jobs: list[EpisodeJob] = field(default_factory=list)

    def file(self, record: dict) -> str:
        """Keep a finished episode's record; the method key it counts for."""
        self.records[record["method"]][record["seed"]] = record
        return record["method"]

    def summary(self, workers: int) -> dict:
        return _summary(self.task, self.methods, self.records, self.seeds, self.first_seed, workers, self.keys,
                        self.additions, self.protocol, self.shift_label)


def plan(task_name: str, methods: list[Method | Entry], episodes: int, first_seed: int, out: Path,
         models_dir: Path = DEFAULT_MODELS, plot_episodes: bool = True,
         sample_variance_m2: float = Settings.sample_variance_m2, protocol: str = "paper",
         with_: str | None = None, without: str | None = None, shift: tuple[tuple[str, float], ...] = (),
         shift_label: str = "", code: str | None = None) -> Plan:
    """The episodes of every --methods entry on one task under `protocol` and `shift`, each learned one of
    ours with --with / --without and its own switches applied (registry.resolve_entries): the records in
    `out` of an earlier run with the same configuration, and the jobs still to run; everything is keyed
    by the entry's label."""
    if episodes > MAX_EPISODES:  # a typo, not a plan: the seeds and jobs alone would not fit in memory
        raise UserError(f"--episodes {episodes} is more than the {MAX_EPISODES} an evaluation may have")
    task = get_task(task_name)
    settings = replace(task.settings(Settings()), sample_variance_m2=sample_variance_m2, protocol=protocol)
    resolved = resolve_entries(methods, with_, without, protocol)  # a bad switch or a repeated entry: one line
    methods = [entry.method for entry, _, _ in resolved]
    keys = [key for _, _, key in resolved]
    additions = {key: chosen for _, chosen, key in resolved}
    for method, key in zip(methods, keys):  # a missing checkpoint shows here, before any episode runs
        if method.learned:
            method.policy(settings, models_dir, additions[key])
    seeds = episode_seeds(first_seed, episodes)
    code = code if code is not None else code_fingerprint()
    configs = {key: config_hash(task, settings, m, models_dir, code, additions[key], shift)
               for m, key in zip(methods, keys)}  # hashes files once
    result = Plan(task, methods, settings, seeds, first_seed, keys, additions, protocol, shift, shift_label,
                  records={key: {} for key in keys})
    for index, seed in seeds:  # episode by episode across methods: partial results stay comparable
        for method, key in zip(methods, keys):
            folder = out / "episodes" / key.replace(" --", "_").replace(" ", "-").replace(",", "+")
            folder.mkdir(parents=True, exist_ok=True)
            config = configs[key]
            earlier = _finished(folder, seed, config)
            if earlier is not None:
                result.records[key][seed] = earlier
            else:
                result.jobs.append(EpisodeJob(method.name, task.name, index, seed, str(folder), config,
                                              str(models_dir), plot_episodes, settings,
                                              tuple(sorted(additions[key])), key, shift, shift_label))
    return result


def evaluate(task_name: str, methods: list[Method | Entry], episodes: int, first_seed: int, workers: int, out: Path,
             console: Console, models_dir: Path = DEFAULT_MODELS, plot_episodes: bool = True,
             sample_variance_m2: float = Settings.sample_variance_m2, protocol: str = "paper",
             with_: str | None = None, without: str | None = None,
             shift: tuple[tuple[str, float], ...] = (), shift_label: str = "", cluster=None) -> dict:
    """Run every method on the same episodes under `protocol` (and the reality-gap `shift`, if any),
    each learned one of ours with --with / --without applied, in `workers` processes or as tasks of a
    connected `cluster` (app/core/cluster.py); write eval.json, eval.md and the plots into `out`."""
    from app.reporting.eval_report import write_report

    p = plan(task_name, methods, episodes, first_seed, out, models_dir, plot_episodes, sample_variance_m2,
             protocol, with_, without, shift, shift_label)
    reused = sum(len(r) for r in p.records.values())
    console.print(f"[bold]deri eval[/] {p.task.name}: {', '.join(p.keys)}; {episodes} episode(s) "
                  f"from seed {first_seed}, {cluster.header() if cluster else f'{workers} worker(s)'}; output in {out}"
                  + (f"; {reused} finished episode(s) reused" if reused else "") + f"; protocol {protocol}"
                  + (f"; shift {shift_label}" if shift_label else ""))
    try:
        run_jobs(p.jobs, workers, {k: list(r.values()) for k, r in p.records.items()},
                 {k: episodes for k in p.records}, p.file, console, cluster)
    finally:  # what finished is reported, also when the run is cut short
        summary = p.summary(workers)
        if any(p.records.values()):
            where = {}
            if cluster is not None:
                from app.evaluation.on_cluster import cluster_metadata

                where = cluster_metadata(cluster, [r for rs in p.records.values() for r in rs.values()])
            write_json(out / "eval.json", {**summary, "provenance": provenance(), **where})
            write_report(summary, out)
    return summary


def run_jobs(jobs: list[EpisodeJob], workers: int, finished: dict[str, list[dict]], totals: dict[str, int],
             file: Callable[[dict], str], console: Console, cluster=None) -> None:
    """Run the jobs, `workers` at a time (or as tasks of `cluster`), with a progress bar per name of
    `totals` (the episodes it counts, `finished` of them done already); `file(record)` keeps each
    finished episode and names its bar."""
    done_so_far = {name: list(records) for name, records in finished.items()}
    with Progress(TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TimeElapsedColumn(), console=console) as progress:
        bars = {name: progress.add_task(_bar_text(name, done_so_far[name]), total=total,
                                        completed=len(done_so_far[name])) for name, total in totals.items()}

        def done(record: dict) -> None:
            name = file(record)
            done_so_far[name].append(record)
            progress.update(bars[name], advance=1, description=_bar_text(name, done_so_far[name]))
            if str(record["reason"]).startswith("error"):
                where = f" ({record['shift']})" if record.get("shift") else ""
                progress.console.print(f"{record['method']}{where} episode {record['seed']}: {record['reason']}",
                                       style="red", markup=False, highlight=False)

        if cluster is not None:
            from app.evaluation.on_cluster import run_episodes_on

            run_episodes_on(cluster, jobs, done)
            return
        if workers <= 1:
            _init_worker()
            for job in jobs:
                done(run_job(job))
            return
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_worker) as pool:
            pending: set[Future] = {pool.submit(run_job, job) for job in jobs}
            try:
                while pending:
                    finished_now, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for future in finished_now:
                        done(future.result())
            except BrokenProcessPool:
                raise worker_died("evaluation") from None
            except BaseException:
                for future in pending:
                    future.cancel()
                raise


def _bar_text(method: str, records: list[dict]) -> str:
    wins = sum(1 for r in records if r["success"])
    return f"{method:<14} {wins}/{len(records)} successes"


def _summary(task: Task, methods: list[Method], records: dict[str, dict[int, dict]], seeds, first_seed: int,
             workers: int, keys: list[str], additions: dict[str, frozenset[str]], protocol: str,
             shift_label: str = "") -> dict:
    from app.policy.additions import ADDITIONS

    per_method = {}
    for method, key in zip(methods, keys):
        finished = [records[key][seed] for _, seed in seeds if seed in records[key]]
        summary = summarise_episodes(finished) if finished else summarise_episodes([])
        summary["episodes"] = [{k: r.get(k) for k in EPISODE_KEYS} for r in finished]
        summary["episodes_finished"] = len(finished)
        summary["errors"] = sum(1 for r in finished if str(r["reason"]).startswith("error"))
        summary["summary"] = method.summary
        summary["policy"] = method.name
        summary["additions"] = [n for n in ADDITIONS if n in additions[key]] if method.learned else []
        per_method[key] = summary
    return add_intervals({"task": task.name, "task_summary": task.summary, "protocol": protocol,
                          **({"shift": shift_label} if shift_label else {}),
                          "episodes_requested": len(seeds),
                          "first_seed": first_seed, "seeds": [s for _, s in seeds], "workers": workers,
                          "stop_distance": task.stop_distance, "success_distance": task.success_distance,
                          "methods": per_method})
