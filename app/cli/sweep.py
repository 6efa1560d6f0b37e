"""`deri sweep`: the reality-gap sweep, methods at nominal and under each shift of the standard set."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from app.cli.cluster_option import cluster_option, cluster_or_none
from app.core.settings import PROTOCOLS
from app.policy.registry import method_names
from app.cli.common import default_out


def sweep_command(
    task: str = typer.Option("goal-reaching", "--task",
                             help="goal-reaching, fixed-position or distant-acquisition."),
    methods: str = typer.Option("deri-igp-gip,tda-oracle", "--methods",
                                help=f"Comma-separated: {', '.join(method_names())}; one of ours may take its "
                                     "own switches, NAME/-ADDITION/+ADDITION (e.g. deri-igp-gip/-rope-guard)."),
    episodes: int = typer.Option(100, "--episodes", min=1, help="Episodes per method and cell (the same ones in each)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of episode 0; episode i uses seed+i in every cell."),
    workers: int = typer.Option(2, "--workers", min=1, max=64, help="Episodes run at once, one process each."),
    out: Path = typer.Option(default_out("sweep"), "--out",
                             help="Folder for sweep.json, sweep.md, sweep.png and cells/<shift>/."),
    models: Optional[Path] = typer.Option(None, "--models", help="Checkpoints of the learned methods [default: the "
                                          "shipped cpu-preset models]."),
    shifts: Optional[str] = typer.Option(None, "--shifts", help="Only the standard set's cells that use one of these "
                                         "shifts (comma-separated, e.g. box-mass,grasp-miss); nominal always runs "
                                         "[default: the whole set]."),
    protocol: str = typer.Option("paper", "--protocol", help=f"Episode rules for every method: {' or '.join(PROTOCOLS)}."),
    episode_plots: bool = typer.Option(False, "--episode-plots/--no-episode-plots",
                                       help="A top-down PNG per episode under cells/<shift>/episodes/<method>/."),
    leave_one_out: bool = typer.Option(False, "--leave-one-out",
                                       help="After each entry of ours, one entry per addition it runs, without "
                                            "that one."),
    cluster: Optional[str] = cluster_option(),
) -> None:
    """Success rate of each method at nominal and under each reality-gap shift (fake world); resumes
    from finished episodes."""
    from app.cli.common import console, prepare_out
    from app.evaluation.sweep import shift_catalogue, sweep
    from app.evaluation.tasks import get_task
    from app.policy.registry import DEFAULT_MODELS, check_protocol, parse_methods, resolve_entries
    from app.policy.registry import leave_one_out as expand  # the option of that name shadows it here
    from app.reporting.sweep_report import sweep_table

    get_task(task)  # an unknown name fails before anything is written
    check_protocol(protocol)
    chosen = parse_methods(methods, fake=True)
    if leave_one_out:
        chosen = expand(chosen, protocol=protocol)
    resolve_entries(chosen, protocol=protocol)  # a switch refused or an entry repeated: before anything is written
    only = None if shifts is None else frozenset(s.strip() for s in shifts.split(",") if s.strip())
    if only is not None and not shift_catalogue().standard_set(only):
        raise typer.BadParameter(f"{shifts!r} selects no cell of the standard set", param_hint="--shifts")
    out = prepare_out(out)
    with cluster_or_none(cluster, workers) as on:
        result = sweep(task, chosen, episodes, seed, workers, out, console, models or DEFAULT_MODELS, protocol, only,
                       episode_plots, on)
    console.print(sweep_table(result))
    minutes = result["wall_s"] / 60
    console.print(f"wrote {out / 'sweep.json'}, {out / 'sweep.md'}, {out / 'sweep.png'} and cells/ (one evaluation "
                  f"per cell) in {minutes:.1f} min")
