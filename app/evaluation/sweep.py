"""`deri sweep`: how far a simulated success rate can be trusted, as the success rate of each method at
nominal and under each reality-gap shift of the standard set (defined in sim_fakes/shifts.py).

Every cell (one shift, or none) is an evaluation of its own in `cells/<shift>/`, on the same episodes
(seed + i) for every method and every cell, so a shift's effect is read pair by pair against nominal.
All cells' episodes run in one pool of workers; each finished episode is written at once, and a later
sweep with the same configuration reuses them (app/evaluation/evaluate.py), so a cut-short sweep resumes.
"""

from __future__ import annotations

import time
from pathlib import Path

from rich.console import Console

from app.evaluation.evaluate import Plan, plan, run_jobs
from app.core.provenance import provenance
from app.policy.registry import DEFAULT_MODELS, Entry, Method
from app.recording.event_log import write_json
from app.reporting.statistics import paired_difference, wilson_interval


def shift_catalogue():
    """The fake world's shifts: their definitions, parser and standard set."""
    from app.rig.devices import simulated

    return simulated("reality-gap-shifts")()


def cell_folder(out: Path, label: str) -> Path:
    return out / "cells" / label.replace(",", "+")


def sweep(task_name: str, methods: list[Method | Entry], episodes: int, first_seed: int, workers: int, out: Path,
          console: Console, models_dir: Path = DEFAULT_MODELS, protocol: str = "paper",
          only: frozenset[str] | None = None, plot_episodes: bool = False, cluster=None) -> dict:
    """Run every method at nominal and under each shift of the standard set (`only`: the cells that use
    one of these shifts); write sweep.json, sweep.md and sweep.png into `out`, and each cell's
    eval.json and eval.md into its folder. The episodes of every cell run in `workers` processes, or as
    tasks of a connected `cluster` (app/core/cluster.py)."""
    from app.evaluation.evaluate import code_fingerprint
    from app.reporting.eval_report import write_report
    from app.reporting.sweep_report import write_sweep_report

    shifts = shift_catalogue()
    cells = ((),) + shifts.standard_set(only)
    code = code_fingerprint()
    plans: dict[str, Plan] = {}
    for shift in cells:
        label = shifts.label(shift)
        plans[label] = plan(task_name, methods, episodes, first_seed, cell_folder(out, label), models_dir,
                            plot_episodes, protocol=protocol, shift=shift if shift else (),
                            shift_label=label if shift else "", code=code)
    keys = list(next(iter(plans.values())).keys)
    finished = {key: [r for p in plans.values() for r in p.records[key].values()] for key in keys}
    jobs = [job for p in plans.values() for job in p.jobs]  # cell by cell: an early stop leaves whole cells
    reused = sum(len(r) for r in finished.values())
    console.print(f"[bold]deri sweep[/] {task_name}: {', '.join(keys)}; {len(cells)} cell(s) (nominal and "
                  f"{len(cells) - 1} shift(s)) of {episodes} episode(s) from seed {first_seed}, "
                  f"{cluster.header() if cluster else f'{workers} worker(s)'}"
                  + (f"; {reused} finished episode(s) reused" if reused else "")
                  + f"; protocol {protocol}; output in {out}")

    def file(record: dict) -> str:
        return plans[record.get("shift") or shifts.NOMINAL].file(record)

    start = time.monotonic()
    try:
        run_jobs(jobs, workers, finished, {key: episodes * len(cells) for key in keys}, file, console, cluster)
    finally:  # what finished is reported, also when the sweep is cut short
        where = {"provenance": provenance()}
        if cluster is not None:
            from app.evaluation.on_cluster import cluster_metadata

            where = cluster_metadata(cluster, [r for p in plans.values() for rs in p.records.values()
                                               for r in rs.values()])
        summaries = {label: p.summary(workers) for label, p in plans.items()}
        for label, summary in summaries.items():
            if any(m["episodes_finished"] for m in summary["methods"].values()):
                write_json(cell_folder(out, label) / "eval.json", {**summary, **where})
                write_report(summary, cell_folder(out, label))
        result = sweep_summary(task_name, protocol, episodes, first_seed, workers, keys, summaries, cells, shifts,
                               time.monotonic() - start)
        if any(c["methods"][k]["episodes_finished"] for c in result["cells"] for k in keys):
            write_json(out / "sweep.json", {**result, **where})
            write_sweep_report(result, out)
    return result


def sweep_summary(task: str, protocol: str, episodes: int, first_seed: int, workers: int, keys: list[str],
                  summaries: dict[str, dict], cells, shifts, wall_s: float) -> dict:
    """Per cell and method: successes, rate, its Wilson interval and the paired difference from nominal."""
    nominal = summaries[shifts.NOMINAL]
    rows = []
    for shift in cells:
        label = shifts.label(shift)
        per_method = {}
        for key in keys:
            m = summaries[label]["methods"][key]
            outcomes = {e["seed"]: bool(e["success"]) for e in m["episodes"]}
            base = {e["seed"]: bool(e["success"]) for e in nominal["methods"][key]["episodes"]}
            both = sorted(set(outcomes) & set(base))
            wins, n = sum(outcomes.values()), len(outcomes)
            per_method[key] = {
                "successes": wins, "episodes_finished": n, "success_rate": wins / n if n else None,
                "success_ci95": list(wilson_interval(wins, n)) if n else None, "errors": m["errors"],
                "vs_nominal": paired_difference([base[s] for s in both], [outcomes[s] for s in both])
                if shift and both else None,
            }
        rows.append({"label": label, "shift": [list(pair) for pair in shift],
                     "changes": "; ".join(f"{name}: {shifts.SHIFTS[name].changes}".replace("VALUE", f"{v:g}")
                                          for name, v in shift) or "the world as the policy learned it",
                     "methods": per_method})
    return {"task": task, "protocol": protocol, "episodes_per_cell": episodes, "first_seed": first_seed,
            "seeds": list(range(first_seed, first_seed + episodes)), "workers": workers, "methods": keys,
            "cells": rows, "wall_s": wall_s,
            "shift_definitions": [dict(zip(("name", "changes", "valid", "standard"), row))
                                  for row in shifts.table_rows()]}
