"""Training GPN, PPN and DPN (Section III-J): AdamW, BCE on logits for the two map nets, MSE for PPN,
validation every epoch, early stopping on the validation loss, the best epoch kept as the checkpoint.

Runs in one process or under torchrun (DDP: RANK, WORLD_SIZE and LOCAL_RANK in the environment): gloo
on CPUs, nccl on GPUs, one data shard per process through DistributedSampler, losses averaged over
all processes, and only rank 0 writes files or draws progress.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on lab servers or CI
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.distributed as dist  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,  # noqa: E402
                           TimeRemainingColumn)
from torch import nn  # noqa: E402
from torch.nn.parallel import DistributedDataParallel  # noqa: E402
from torch.utils.data import DataLoader, DistributedSampler, RandomSampler  # noqa: E402

from app.core.errors import UserError  # noqa: E402
from app.core.provenance import software_version  # noqa: E402
from app.policy.nets.checkpoints import checkpoint_path, load_checkpoint, save_checkpoint  # noqa: E402
from app.learning.dataset import SPLITS, BatchCollate, DatasetInfo, SplitData, open_dataset  # noqa: E402
from app.policy.nets.models import NET_NAMES, build_net  # noqa: E402
from app.policy.nets.onnx_nets import export_onnx, onnx_path  # noqa: E402
from app.policy.nets.presets import Preset, get_preset  # noqa: E402
from app.policy.nets.threads import cpu_threads  # noqa: E402

# The loss each net is judged by, and its unit (PPN's MSE is over the three coordinates, in m^2).
LOSS_NAME = {"gpn": "bce", "ppn": "mse_m2", "dpn": "bce"}


@dataclass(frozen=True)
class TrainOptions:
    epochs: int | None = None  # None: the preset's
    batch_size: int | None = None  # per process
    lr: float | None = None
    patience: int | None = None
    max_instances: int | None = None
    workers: int = 0  # DataLoader worker processes; encoding is light next to a training step on CPU
    device: str = "auto"
    seed: int = 0
    init_from: Path | None = None  # a models folder: start each net from its <net>.pt (fine-tuning)


@dataclass(frozen=True)
class Distributed:
    rank: int
    world_size: int
    local_rank: int
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def sum(self, values: list[float]) -> list[float]:
        t = torch.tensor(values, dtype=torch.float64, device=self.device)
        if self.world_size > 1:
            dist.all_reduce(t)
        return t.tolist()


def start_distributed(device: str) -> Distributed:
    """Join the torchrun process group if there is one, and pick this process's device and threads."""
    if device not in ("auto", "cpu", "cuda"):
        raise UserError(f"--device {device!r}: choose auto, cpu or cuda")
    if device == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device is visible to torch")
    use_cuda = device == "cuda" or (device == "auto" and torch.cuda.is_available())
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    local_world = int(os.environ.get("LOCAL_WORLD_SIZE", str(world)))
    dev = torch.device(f"cuda:{local_rank}" if use_cuda else "cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    torch.set_num_threads(cpu_threads(local_world))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo")
    return Distributed(rank, world, local_rank, dev)


def stop_distributed() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()


def _loader(split: SplitData, net: str, info: DatasetInfo, batch_size: int, sampler, workers: int) -> DataLoader:
    return DataLoader(split, batch_size=batch_size, sampler=sampler, collate_fn=BatchCollate(split, net, info.map_config),
                      num_workers=workers, drop_last=False)


def evaluate(model: nn.Module, net: str, split: SplitData, info: DatasetInfo, batch_size: int, ctx: Distributed,
             workers: int = 0) -> dict[str, float]:
    """Losses over a whole split in eval mode; each process takes every world_size-th instance."""
    if len(split) == 0:
        return {}
    mine = list(range(ctx.rank, len(split), ctx.world_size))
    model.eval()
    # Per-instance mean loss; PPN also the Euclidean error; GPN/DPN also the BCE's floor, the targets'
    # own entropy (soft blobs cannot be matched below it; 0.0025 for sigma-1 blobs at w = 64).
    loss_sum, second_sum = 0.0, 0.0
    with torch.no_grad():
        for x, y in _loader(split, net, info, batch_size, mine, workers):
            out = model(x.to(ctx.device))
            y = y.to(ctx.device)
            if net == "ppn":
                squared = ((out - y) ** 2).sum(dim=1)
                loss_sum += float(squared.sum()) / 3  # MSELoss averages over the 3 coordinates
                second_sum += float(squared.sqrt().sum())
            else:
                bce = nn.functional.binary_cross_entropy_with_logits(out, y, reduction="none")
                loss_sum += float(bce.mean(dim=(1, 2)).sum())
                second_sum += float(nn.functional.binary_cross_entropy(y, y, reduction="none").mean(dim=(1, 2)).sum())
    loss_sum, second_sum, n = ctx.sum([loss_sum, second_sum, float(len(mine))])
    if net == "ppn":
        return {"mse_m2": loss_sum / n, "rmse_m": math.sqrt(loss_sum / n), "mean_error_m": second_sum / n}
    return {"bce": loss_sum / n, "bce_floor": second_sum / n}


def _criterion(net: str) -> nn.Module:
    return nn.MSELoss() if net == "ppn" else nn.BCEWithLogitsLoss()


def _progress(console: Console, disable: bool, transient: bool = False) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[rate]:>6.0f} samples/s"), TextColumn("loss {task.fields[loss]:.3g}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=console, disable=disable, transient=transient)


def train_net(net: str, splits: dict[str, SplitData], info: DatasetInfo, preset: Preset, opts: TrainOptions,
              ctx: Distributed, out: Path, dataset_meta: dict, console: Console) -> dict:
    """Train one net; rank 0 saves the best epoch to out/<net>.pt. Returns the net's report."""
    epochs = opts.epochs or preset.epochs
    batch = opts.batch_size or preset.batch_size
    patience = opts.patience or preset.patience
    torch.manual_seed(opts.seed)  # every rank builds the same weights; DDP also broadcasts rank 0's
    model = build_net(net, preset)
    initialised_from = None
    if opts.init_from is not None:  # the same preset's trained weights (load_checkpoint checks them)
        trained, meta = load_checkpoint(checkpoint_path(opts.init_from, net), net, preset.name)
        model.load_state_dict(trained.state_dict())
        initialised_from = {"checkpoint": str(checkpoint_path(opts.init_from, net)), "dataset": meta.get("dataset")}
    model = model.to(ctx.device)
    wrapped = DistributedDataParallel(model, device_ids=[ctx.device] if ctx.device.type == "cuda" else None) \
        if ctx.world_size > 1 else model
    optimizer = torch.optim.AdamW(model.parameters(), lr=opts.lr or preset.lr, weight_decay=preset.weight_decay)
    criterion = _criterion(net)
    train = splits["train"]
    if ctx.world_size > 1:
        sampler = DistributedSampler(train, num_replicas=ctx.world_size, rank=ctx.rank, shuffle=True, seed=opts.seed)
    else:
        sampler = RandomSampler(train, generator=torch.Generator().manual_seed(opts.seed))
    loader = _loader(train, net, info, batch, sampler, opts.workers)
    # Cosine decay of the rate over all planned steps: at a constant rate the validation loss of DPN and
    # PPN jumped by up to 2x between epochs (the shipped cpu-preset models, 6,500 instances); a decaying one settles.
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs * len(loader))
    key = LOSS_NAME[net]
    curve = {"train": [], "validation": []}
    best = {"loss": math.inf, "epoch": 0, "state": None}
    started = time.perf_counter()
    samples_seen = 0
    with _progress(console, disable=not ctx.is_main) as progress:
        for epoch in range(1, epochs + 1):
            if isinstance(sampler, DistributedSampler):
                sampler.set_epoch(epoch)
            task = progress.add_task(f"{net} epoch {epoch}/{epochs}", total=len(loader), rate=0.0, loss=math.nan)
            wrapped.train()
            loss_sum, count, t0 = 0.0, 0, time.perf_counter()
            for x, y in loader:
                x, y = x.to(ctx.device, non_blocking=True), y.to(ctx.device, non_blocking=True)
                loss = criterion(wrapped(x), y)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                schedule.step()
                loss_sum += float(loss.detach()) * len(x)
                count += len(x)
                progress.update(task, advance=1, loss=loss_sum / count,
                                rate=count * ctx.world_size / (time.perf_counter() - t0))
            loss_sum, count = ctx.sum([loss_sum, float(count)])
            samples_seen += int(count)
            validation = evaluate(model, net, splits["validation"], info, batch, ctx, opts.workers)
            curve["train"].append(loss_sum / count)
            curve["validation"].append(validation[key])
            if not all(math.isfinite(v) for v in (curve["train"][-1], validation[key])):
                raise UserError(f"{net}: the loss became {curve['train'][-1]:.3g} (train), {validation[key]:.3g} "
                                f"(validation) in epoch {epoch}; try a lower --lr than {opts.lr or preset.lr:g}")
            progress.update(task, description=f"{net} epoch {epoch}/{epochs} validation {key} {validation[key]:.4g}")
            if validation[key] < best["loss"]:
                best = {"loss": validation[key], "epoch": epoch, "state": copy.deepcopy(model.state_dict())}
                if ctx.is_main:
                    save_checkpoint(checkpoint_path(out, net), net, model, preset, info.map_config, dataset_meta,
                                    {"validation": validation}, epoch)
            elif epoch - best["epoch"] >= patience:
                break  # every rank sees the same averaged validation loss, so all stop together
    seconds = time.perf_counter() - started
    model.load_state_dict(best["state"])
    metrics = {name: evaluate(model, net, splits[name], info, batch, ctx, opts.workers) for name in SPLITS}
    if ctx.is_main:
        save_checkpoint(checkpoint_path(out, net), net, model, preset, info.map_config, dataset_meta, metrics,
                        best["epoch"])
        export_onnx(model, net, checkpoint_path(out, net), info.map_config.size)  # what decisions run on the CPU
    return {"loss": key, "metrics": metrics, "best_epoch": best["epoch"], "epochs_run": len(curve["train"]),
            "curve": curve, "train_seconds": round(seconds, 1),
            "samples_per_second": round(samples_seen / seconds, 1),
            "instances": {name: len(splits[name]) for name in SPLITS}, "batch_size_per_process": batch,
            "processes": ctx.world_size, "checkpoint": checkpoint_path(out, net).name,
            "initialised_from": initialised_from,
            "onnx": onnx_path(checkpoint_path(out, net)).name}


def plot_curves(nets: dict[str, dict], path: Path) -> None:
    nets = {net: r for net, r in nets.items() if "curve" in r}  # a net copied without its record has none
    fig, axes = plt.subplots(1, len(nets), figsize=(4.5 * len(nets), 3.6), squeeze=False)
    for ax, (net, report) in zip(axes[0], nets.items()):
        epochs = np.arange(1, len(report["curve"]["train"]) + 1)
        ax.plot(epochs, report["curve"]["train"], "o-", label="train")
        ax.plot(epochs, report["curve"]["validation"], "s-", label="validation")
        ax.axvline(report["best_epoch"], color="grey", linestyle=":", label="best (kept)")
        ax.set_yscale("log")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        copied = " (copied)" if "copied_from" in report else ""
        ax.set_title(f"{net.upper()}{copied} {'MSE (m²)' if report['loss'] == 'mse_m2' else 'BCE'}")
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _merge_report(out: Path, report: dict) -> dict:
    """Training one net keeps the other nets' entries of an earlier run of the same preset and data."""
    path = out / "report.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError):
            old = {}
        if all(old.get(k) == report[k] for k in ("preset", "map_size", "software_version")) \
                and old.get("dataset", {}).get("manifest_sha256") == report["dataset"]["manifest_sha256"]:
            report["nets"] = {**old.get("nets", {}), **report["nets"]}
    return report


def _complete_from(source: Path, out: Path, report: dict, wanted: tuple[str, ...] = NET_NAMES) -> None:
    """Fine-tuning some nets into a new folder: the nets it lacks of `wanted` come as they are from the
    folder the tuned ones started from, so that `out` is a models folder the policy loads. Their report
    entries come along, marked with where they came from and the data they learned from."""
    if out.resolve() == Path(source).resolve():
        return
    try:
        earlier = json.loads((Path(source) / "report.json").read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        earlier = {}
    for net in wanted:
        checkpoint = checkpoint_path(out, net)
        if net in report["nets"] or checkpoint.exists():
            continue
        for path in (checkpoint_path(source, net), onnx_path(checkpoint_path(source, net))):
            if path.is_file():
                shutil.copy2(path, out / path.name)
        report["nets"][net] = {**earlier.get("nets", {}).get(net, {}), "dataset": earlier.get("dataset"),
                               "copied_from": str(checkpoint_path(source, net))}


def _on_every_rank(ctx: Distributed, step):
    """Run a step that may fail on some ranks only (a path missing on one node): all ranks stop together
    rather than the others waiting for a collective that never comes."""
    error = None
    try:
        result = step()
    except UserError as exc:
        error = exc
    if ctx.sum([1.0 if error else 0.0])[0] > 0:
        raise error or UserError("another training process stopped; see its message (rank 0 prints it)")
    return result


def run_training(nets: list[str], data: Path, preset_name: str, out: Path, opts: TrainOptions,
                 console: Console) -> dict | None:
    """Train `nets` in turn on the dataset; returns the report on rank 0 (None on other ranks)."""
    preset = get_preset(preset_name)
    unknown = [n for n in nets if n not in NET_NAMES]
    if unknown:
        raise UserError(f"unknown net {unknown[0]!r}; choose gpn, ppn, dpn or all")
    ctx = start_distributed(opts.device)
    if ctx.is_main:
        threads = "" if ctx.device.type == "cuda" else f", {torch.get_num_threads()} thread(s) each"
        console.print(f"training on {ctx.device}, {ctx.world_size} process(es){threads}", highlight=False)
    try:
        def make_out() -> None:
            if ctx.is_main:
                try:
                    out.mkdir(parents=True, exist_ok=True)
                except OSError as exc:
                    raise UserError(f"cannot write to --out {out}: {exc.strerror or exc}") from None

        def read() -> tuple[dict[str, SplitData], DatasetInfo]:
            with _progress(console, disable=not ctx.is_main, transient=True) as progress:
                task = progress.add_task(f"reading {data}", total=None, rate=0.0, loss=math.nan)
                return open_dataset(data, preset.map_size, preset.name, opts.max_instances,
                                    on_shard=lambda done, total: progress.update(task, completed=done, total=total))

        _on_every_rank(ctx, make_out)
        splits, info = _on_every_rank(ctx, read)
        dataset_meta = {"folder": str(data), "manifest_sha256": info.manifest_sha256,
                        "software_version": info.software_version,
                        "instances": {name: len(splits[name]) for name in SPLITS}}
        if info.keeps_other_rope:  # the policy then shows DPN every rope too (app/policy/deri_igp/)
            dataset_meta["keeps_other_rope"] = True
        if info.primitive != "igp":  # DeRi-Bot's data: the held end is the pull's start, nothing is grasped
            dataset_meta["primitive"] = info.primitive
            if "gpn" in nets:
                raise UserError(f"{data}: made with --primitive {info.primitive} (the rope's end held from the "
                                "start), which has no grasps for GPN to learn; train ppn,dpn on it")
        report = {"preset": preset.name, "map_size": preset.map_size, "software_version": software_version(),
                  "dataset": dataset_meta, "nets": {}}
        for net in nets:
            report["nets"][net] = train_net(net, splits, info, preset, opts, ctx, out, dataset_meta, console)
        if ctx.is_main:
            report = _merge_report(out, report)
            if opts.init_from is not None:
                # DeRi-Bot's folder holds PPN and DPN only: its rope end is held, nothing is grasped
                _complete_from(opts.init_from, out, report, ("ppn", "dpn") if info.primitive == "held" else NET_NAMES)
            (out / "report.json").write_text(json.dumps(report, indent=2))
            plot_curves(report["nets"], out / "curves.png")
        if ctx.world_size > 1:
            # Leave together: a rank that tore gloo down while rank 0 still wrote was seen to abort.
            dist.barrier()
        return report if ctx.is_main else None
    finally:
        stop_distributed()
