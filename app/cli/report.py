"""`deri report`: the reproduction report (Tables I and II, distant acquisition, our method and its
leave-one-out ablation) from the output folders of `deri eval`, into docs/results.md or a file of its own."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def report_command(
    runs: list[Path] = typer.Argument(..., help="Output folders of `deri eval` (each holds an eval.json)."),
    into: Optional[Path] = typer.Option(None, "--into", help="A markdown document to put the report in, between "
                                        "its `deri report` begin and end lines (docs/results.md has them)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the report to this file instead."),
) -> None:
    """Sort every run's rows into the report's sections, each table with its protocol, seeds, commit and
    the command that reruns it; print it, or write it --into a document or to --out."""
    from app.cli.common import console
    from app.core.errors import UserError
    from app.reporting.reproduction import build_report, load_runs, write_into

    if into is not None and out is not None:
        raise UserError("give --into or --out, not both")
    report = build_report(load_runs(runs))
    if into is not None:
        write_into(into, report)
        console.print(f"wrote the report from {len(runs)} run(s) into {into}")
    elif out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(report)
        console.print(f"wrote {out}")
    else:
        typer.echo(report, nl=False)  # plain markdown, unwrapped, for a pipe or a file
