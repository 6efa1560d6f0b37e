"""What deri-igp-gip would score with a perfect DPN: every candidate's outcome taken from the simulator.

The policy is deri-igp-gip as shipped (the same GPN grasps, PPN pulls, Gaussian samples and selection
rules, app/policy/deri_igp.py), but step 4's outcome maps come from trying each candidate in the fake
world and putting it back (sim_fakes/rehearsal.py): a blob (the label's width) where the box really
went, clipped to the window's edge when it went beyond. What it solves that the shipped policy fails
is down to DPN's error; what it still fails is down to the candidates the grasps and samples offer, or
to the rules. It is no upper bound: the rules were tuned against DPN's maps, and a run of 50 may lose
episodes the shipped policy wins (README, Evaluation).

Each decision runs every candidate (about 22) through the physics, so an episode takes about 20 times
as long as with DPN. Episodes already written to OUT are skipped (the run resumes).

Run: `.venv/bin/python benchmarks/perfect_predictor.py --seed 21000 --episodes 50 --out runs/perfect-21000`
Or only where the shipped policy failed, paired with its outcomes:
`.venv/bin/python benchmarks/perfect_predictor.py --failures-in runs/final-15000 runs/all-22000 --out runs/perfect-fails`
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from app.event_log import read_events  # noqa: E402
from app.perception.maps import pixel_blob  # noqa: E402
from app.policy.deri_igp import DeRiIGP  # noqa: E402
from app.policy.types import IGPAction  # noqa: E402
from benchmarks.failure_anatomy import CLASSES, episodes, failure_class  # noqa: E402

METHOD = "deri-igp-gip"
TASK = "goal-reaching"


class PerfectPredictor(DeRiIGP):
    """deri-igp-gip whose outcome maps are the simulator's (set `rig` before each episode); with
    `noise_m`, each outcome is moved by an independent Gaussian draw of that standard deviation per
    axis (a predictor that is right on average, with a given scatter)."""

    rig = None
    noise_m = 0.0
    noise = np.random.default_rng(0)

    def _outcome_maps(self, rows) -> np.ndarray:
        from sim_fakes.rehearsal import rehearse

        maps = []
        for p, pull, _ in rows:
            box_world = rehearse(self.rig, IGPAction(p.index, p.grasp, (pull,)), self.settings)
            box_world = box_world + self.noise.normal(0.0, self.noise_m, 2) if self.noise_m else box_world
            T = np.linalg.inv(np.asarray(p.agent.T_world_base, dtype=float))
            box_base = (T @ np.array([*box_world, 0.0, 1.0]))[:2]
            window = p.maps.window
            rc = np.clip(window.to_pixel(box_base)[0], 0, window.size - 1)
            maps.append(pixel_blob(rc, window.size, window.sigma))
        return np.stack(maps)


_policy: PerfectPredictor | None = None


def _init_worker() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("OMP_NUM_THREADS", "1")


def run_one(job: tuple[int, int, str, float]) -> dict:
    """One episode (index, seed) with the perfect predictor; its record, also written to OUT."""
    global _policy
    from app.episode import run_episode
    from app.event_log import EventLog
    from app.policy.deri_igp import make_policy
    from app.rig import RigRequest, open_episode
    from app.settings import Settings
    from app.tasks import get_task

    index, seed, out, noise_m = job
    task = get_task(TASK)
    settings = task.settings(Settings())
    if _policy is None:
        shipped = make_policy(METHOD, settings, Path("models/cpu"))
        _policy = PerfectPredictor(shipped.models, settings, shipped.options, METHOD)
    request = RigRequest(fake=True, n_agents=task.n_agents, task=TASK, episode_index=index)
    folder = Path(out)
    with EventLog(folder / f"events_{seed:05d}.jsonl") as log, open_episode(request, settings, seed) as rig:
        _policy.rig, _policy.noise_m, _policy.noise = rig, noise_m, np.random.default_rng([seed, 7])
        result = run_episode(rig, _policy, settings, seed, log)
    record = {"seed": seed, "index": index, "success": result.success, "final_offset": result.final_offset,
              "shortest_offset": result.shortest_offset, "steps": result.steps, "reason": result.reason}
    (folder / f"episode_{seed:05d}.json").write_text(json.dumps(record))
    return record


def shipped_outcomes(folders: list[Path]) -> dict[int, tuple[dict, list[dict]]]:
    """seed -> deri-igp-gip's (episode record, events), from `deri eval` output folders."""
    out = {}
    for folder in folders:
        out.update(episodes(folder, METHOD))
    return out


def paired_counts(shipped: dict[int, dict], perfect: dict[int, dict]) -> dict[str, int]:
    """How the episodes both ran split by (shipped success, perfect-predictor success)."""
    counts = {"both": 0, "perfect only": 0, "shipped only": 0, "neither": 0}
    for seed in sorted(set(shipped) & set(perfect)):
        a, b = bool(shipped[seed]["success"]), bool(perfect[seed]["success"])
        counts["both" if a and b else "perfect only" if b else "shipped only" if a else "neither"] += 1
    return counts


def fixed_by_class(shipped: dict[int, tuple[dict, list[dict]]], perfect: dict[int, dict]) -> dict[str, list[int]]:
    """For the shipped failures that also ran here: per failure class (benchmarks/failure_anatomy.py),
    [failures, successes with the perfect predictor]."""
    table = {c: [0, 0] for c in CLASSES}
    for seed, (record, events) in shipped.items():
        if not record["success"] and seed in perfect:
            row = table[failure_class(events)]
            row[0] += 1
            row[1] += int(perfect[seed]["success"])
    return table


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, help="first seed (with --episodes)")
    parser.add_argument("--episodes", type=int, default=50)
    parser.add_argument("--failures-in", type=Path, nargs="+", default=[],
                        help="deri eval folders: run only the seeds deri-igp-gip failed there")
    parser.add_argument("--against", type=Path, nargs="+", default=[],
                        help="deri eval folders with deri-igp-gip's outcomes on the same seeds, to pair with")
    parser.add_argument("--noise-m", type=float, default=0.0,
                        help="scatter the simulator's outcomes by this standard deviation per axis (m)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args(argv)
    console = Console()
    shipped = shipped_outcomes(args.failures_in + args.against)
    if args.failures_in:
        jobs = [(r["index"], seed, str(args.out), args.noise_m)
                for seed, (r, _) in sorted(shipped_outcomes(args.failures_in).items()) if not r["success"]]
    elif args.seed is not None:
        jobs = [(i, args.seed + i, str(args.out), args.noise_m) for i in range(args.episodes)]
    else:
        parser.error("give --seed (with --episodes) or --failures-in")
    args.out.mkdir(parents=True, exist_ok=True)
    records = {}
    for _, seed, _, _ in jobs:
        done = args.out / f"episode_{seed:05d}.json"
        if done.exists():
            records[seed] = json.loads(done.read_text())
    todo = [j for j in jobs if j[1] not in records]
    with Progress(console=console) as progress, get_context("spawn").Pool(args.workers, _init_worker) as pool:
        bar = progress.add_task(f"{METHOD}, perfect predictor", total=len(jobs), completed=len(jobs) - len(todo))
        for record in pool.imap_unordered(run_one, todo):
            records[record["seed"]] = record
            progress.advance(bar)
    done = [records[s] for _, s, _, _ in jobs]
    table = Table(title=f"{METHOD} with the simulator's outcomes in place of DPN's ({TASK})")
    for column in ("episodes", "success rate", "final offset (m)", "steps"):
        table.add_column(column, justify="right")
    table.add_row(str(len(done)), f"{np.mean([r['success'] for r in done]):.0%}",
                  f"{np.nanmean([r['final_offset'] for r in done]):.3f}", f"{np.mean([r['steps'] for r in done]):.1f}")
    console.print(table)
    paired = paired_counts({seed: r for seed, (r, _) in shipped.items()}, records)
    by_class = fixed_by_class(shipped, records)
    if sum(paired.values()):
        console.print("paired with the shipped DPN's outcomes: " + ", ".join(f"{k} {v}" for k, v in paired.items()))
        console.print("its failures, by class, and how many the perfect predictor solved: "
                      + ", ".join(f"{c} {n} ({k})" for c, (n, k) in by_class.items()))
    own_failures = {c: 0 for c in CLASSES}
    for r in done:
        if not r["success"]:
            own_failures[failure_class(read_events(args.out / f"events_{r['seed']:05d}.jsonl")[0])] += 1
    console.print("the perfect predictor's own failures, by class: "
                  + ", ".join(f"{c} {n}" for c, n in own_failures.items()))
    (args.out / "summary.json").write_text(json.dumps({"episodes": done, "paired": paired, "by_class": by_class,
                                                       "own_failures": own_failures}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
