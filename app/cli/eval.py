"""`deri eval`: the paper's comparison (Tables I and II) on the same episodes, in the fake world."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from app.cli.cluster_option import cluster_option, cluster_or_none
from app.core.errors import UserError
from app.core.settings import PROTOCOLS
from app.policy.additions import ADDITIONS
from app.policy.registry import method_names
from app.cli.common import default_out


def eval_command(
    fake: bool = typer.Option(False, "--fake", help="Evaluate in the MuJoCo stand-in world (the only place it runs)."),
    task: str = typer.Option("goal-reaching", "--task",
                             help="goal-reaching, fixed-position or distant-acquisition."),
    methods: str = typer.Option("tda,g-tda,tda-oracle,g-tda-oracle", "--methods",
                                help=f"Comma-separated: {', '.join(method_names())}; one of ours may take its "
                                     "own switches, NAME/-ADDITION/+ADDITION (e.g. deri-igp-gip/-rope-guard), "
                                     "and be listed again with others."),
    episodes: int = typer.Option(50, "--episodes", min=1, help="Episodes per method (the same ones for each)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of episode 0; episode i uses seed+i."),
    workers: int = typer.Option(2, "--workers", min=1, max=64, help="Episodes run at once, one process each."),
    out: Path = typer.Option(default_out("eval"), "--out", help="Folder for eval.json, eval.md, plots, episodes/."),
    models: Optional[Path] = typer.Option(None, "--models", help="Checkpoints of the learned methods [default: the shipped cpu-preset models]."),
    sample_variance: float = typer.Option(0.5, "--sample-variance", min=0.0,
                                          help="Variance (m^2, per axis) of DeRi-IGP's pull samples; the paper's is 0.5."),
    episode_plots: bool = typer.Option(True, "--episode-plots/--no-episode-plots",
                                       help="A top-down PNG per episode under episodes/<method>/."),
    with_: Optional[str] = typer.Option(None, "--with", help=f"Our additions to switch on in every entry "
                                        f"that takes switches (an entry's own switch wins): {', '.join(ADDITIONS)}."),
    without: Optional[str] = typer.Option(None, "--without",
                                          help="Our additions to switch off in every entry that takes switches, "
                                               "e.g. settle (an entry's own switch wins)."),
    leave_one_out: bool = typer.Option(False, "--leave-one-out",
                                       help="After each entry of ours, one entry per addition it runs, without "
                                            "that one (a leave-one-out ablation in one evaluation)."),
    protocol: str = typer.Option("paper", "--protocol",
                                 help=f"Episode rules for every method: {' or '.join(PROTOCOLS)} (paper: Section "
                                      "V-C, no method stops early; settle: any may end inside the success distance)."),
    shift: Optional[str] = typer.Option(None, "--shift", metavar="NAME=VALUE[,NAME=VALUE]",
                                        help="A reality-gap shift of the fake world in every episode, e.g. "
                                             "box-mass=2 or camera-offset-mm=5,camera-tilt-deg=0.5; a wrong name "
                                             "lists them all (docs/results.md, Reality-gap sweep)."),
    cluster: Optional[str] = cluster_option(),
) -> None:
    """Evaluate methods side by side on the same episodes of a task; resumes from finished episodes."""
    from app.cli.common import console, prepare_out
    from app.evaluation.evaluate import evaluate
    from app.reporting.eval_report import results_table
    from app.policy.registry import DEFAULT_MODELS, check_protocol, parse_methods, resolve_entries
    from app.policy.registry import leave_one_out as expand  # the option of that name shadows it here
    from app.evaluation.tasks import get_task

    if shift is not None and not fake:
        raise UserError("--shift changes the fake world: add --fake")
    if not fake:
        raise UserError("deri eval runs in the fake world only: add --fake")
    get_task(task)  # an unknown name fails before anything is written
    shifted, shift_label = parse_shift(shift)
    check_protocol(protocol)
    chosen = parse_methods(methods, fake=True)
    if leave_one_out:
        chosen = expand(chosen, with_, without, protocol)
    resolve_entries(chosen, with_, without, protocol)  # a bad switch or a repeated entry: before anything is written
    out = prepare_out(out)
    with cluster_or_none(cluster, workers) as on:
        summary = evaluate(task, chosen, episodes, seed, workers, out, console, models or DEFAULT_MODELS,
                           episode_plots, sample_variance, protocol, with_, without, shifted, shift_label, on)
    console.print(results_table(summary))
    console.print(f"wrote {out / 'eval.json'}, {out / 'eval.md'}, {out / 'eval_success.png'}, "
                  f"{out / 'eval_offsets.png'} and episodes/ (one record per episode)")


def parse_shift(text: str | None) -> tuple[tuple[tuple[str, float], ...], str]:
    """--shift's (name, value) pairs and its label as the fake world's shifts define them; ((), "") for none."""
    if text is None:
        return (), ""
    from app.rig.devices import simulated

    shifts = simulated("reality-gap-shifts")()
    parsed = shifts.parse(text)
    return parsed, shifts.label(parsed)
