"""`deri train gpn|ppn|dpn|all|ppn,dpn...`: train the learned IGP networks on a `deri datagen` dataset.

On several GPUs or machines, start it through torchrun, e.g. two processes on one machine:
    torchrun --nproc_per_node 2 -m app.cli.train all --data DIR --preset paper --out DIR
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from app.cli.common import console, default_out
from app.core.errors import UserError


def parse_nets(text: str) -> list[str]:
    """`gpn`, `ppn`, `dpn`, `all` or a comma-separated list (`ppn,dpn`), trained in the order gpn, ppn,
    dpn; one line for an unknown or repeated name."""
    from app.policy.nets.models import NET_NAMES

    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(NET_NAMES)
    unknown = [n for n in names if n not in NET_NAMES]
    if unknown or not names:
        raise UserError(f"unknown net {(unknown or [text])[0]!r}; choose gpn, ppn, dpn, all or a comma list "
                        "such as ppn,dpn")
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise UserError(f"net {', '.join(repeated)} named more than once")
    return [n for n in NET_NAMES if n in names]


def train(
    net: str = typer.Argument(..., help="Which networks to train: gpn, ppn, dpn, all, or a comma list such as "
                                        "ppn,dpn (trained in the order gpn, ppn, dpn)."),
    data: Path = typer.Option(..., "--data", help="Dataset folder written by `deri datagen`."),
    preset: str = typer.Option("cpu", "--preset", help="Network size: cpu (trains on this machine) or paper."),
    out: Path = typer.Option(default_out("models"), "--out", help="Folder for <net>.pt and .onnx, report.json, curves.png."),
    epochs: int | None = typer.Option(None, "--epochs", min=1, help="Most epochs (default: the preset's)."),
    batch_size: int | None = typer.Option(None, "--batch-size", min=1, help="Batch size per process."),
    lr: float | None = typer.Option(None, "--lr", min=0.0, help="AdamW learning rate (default: the preset's)."),
    patience: int | None = typer.Option(None, "--patience", min=1,
                                           help="Stop after this many epochs without a better validation loss."),
    max_instances: int | None = typer.Option(None, "--max-instances", min=1,
                                                help="Use only the first N grasped instances, for a quick run."),
    workers: int = typer.Option(0, "--workers", min=0, help="DataLoader worker processes per training process."),
    device: str = typer.Option("auto", "--device", help="auto, cpu or cuda."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the weights and the batch order."),
    init: Optional[Path] = typer.Option(None, "--init", help="Models folder to start each net from (fine-tuning), "
                                                             "instead of random weights; same preset."),
) -> None:
    """Train GPN, PPN and/or DPN; keeps the best epoch of each as a checkpoint with its metadata."""
    from app.learning.training import TrainOptions, run_training

    nets = parse_nets(net)
    opts = TrainOptions(epochs=epochs, batch_size=batch_size, lr=lr, patience=patience, max_instances=max_instances,
                        workers=workers, device=device, seed=seed, init_from=init)
    report = run_training(nets, data, preset, out, opts, console)
    if report is not None:  # rank 0
        console.print(results_table(report))
        for net, r in report["nets"].items():
            if "copied_from" in r:
                console.print(f"{net.upper()}: copied unchanged from {r['copied_from']}", highlight=False)
        console.print(f"checkpoints (.pt, and .onnx for decisions on the CPU), report.json and curves.png in {out}",
                      highlight=False)


def export_onnx(
    models: Path = typer.Option(default_out("models"), "--models", help="Folder with gpn.pt, ppn.pt and dpn.pt."),
) -> None:
    """Write gpn.onnx, ppn.onnx and dpn.onnx beside the checkpoints, as `deri train` does at its end, where
    they are missing, damaged or of other weights: the learned policy runs them in onnxruntime on the
    CPU, 2-4x faster than torch at these sizes."""
    from app.policy.nets.checkpoints import export_onnx_models

    with console.status(f"exporting the nets in {models}"):
        written, current = export_onnx_models(models)
    for label, paths in (("wrote", written), ("already made from these checkpoints:", current)):
        if paths:
            console.print(f"{label} " + ", ".join(str(p) for p in paths), highlight=False, soft_wrap=True)


def results_table(report: dict) -> Table:
    table = Table(title=f"preset {report['preset']}, {report['map_size']} x {report['map_size']} maps, "
                        f"best epoch of each net on train / validation / test")
    for col in ("net", "measure", "train", "validation", "test", "best epoch", "epochs", "time"):
        table.add_column(col, justify="right")
    # PPN: MSE is per coordinate (m²); RMSE its root (m); mean error the mean 3-D distance (m).
    # GPN/DPN: the BCE floor is the soft targets' own entropy, the lowest BCE any net can reach.
    measures = {"bce": "BCE", "bce_floor": "BCE floor", "mse_m2": "MSE m²", "rmse_m": "RMSE m",
                "mean_error_m": "mean error m"}
    for net, r in report["nets"].items():
        if "copied_from" in r:  # not trained in this run (fine-tuning the others): named below the table
            continue
        keys = [k for k in measures if k in r["metrics"]["train"]]
        for i, key in enumerate(keys):
            values = [f"{r['metrics'][s][key]:.4g}" if key in r["metrics"][s] else "-"
                      for s in ("train", "validation", "test")]
            extra = [str(r["best_epoch"]), str(r["epochs_run"]), f"{r['train_seconds']:.0f} s"] if i == 0 else ["", "", ""]
            table.add_row(net.upper() if i == 0 else "", measures[key], *values, *extra)
    return table


if __name__ == "__main__":  # `python -m app.cli.train ...` (how torchrun starts it): the CLI's error handling
    from app.cli.main import main

    sys.argv[1:1] = ["train"]
    main()
