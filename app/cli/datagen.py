"""`deri datagen`: generate the simulated IGP dataset; `deri datagen merge`: join shard sets."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from app.cli.cluster_option import cluster_option, cluster_or_none
from app.core.errors import UserError

from app.cli.common import console
datagen_app = typer.Typer(
    help="Simulated grasp-pull instances for training GPN, PPN and DPN (paper, Section III-G).",
    invoke_without_command=True, no_args_is_help=False)


@datagen_app.callback(invoke_without_command=True)
def datagen(
    ctx: typer.Context,
    out: Optional[Path] = typer.Option(None, "--out", help="Dataset folder (manifest.json, shards/, overview.png)."),
    instances: Optional[int] = typer.Option(None, "--instances", min=1, help="Instances in the whole dataset."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the dataset; shard i is the same wherever it is made."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes, one MuJoCo each (one per core)."),
    shard: int = typer.Option(0, "--shard", min=0, help="Make only shards i with i % num-shards == shard."),
    num_shards: int = typer.Option(1, "--num-shards", min=1, help="Machines (or jobs) sharing the dataset."),
    actions_per_scene: int = typer.Option(5, "--actions-per-scene", min=1, help="IGP actions before a reset."),
    shard_size: int = typer.Option(100, "--shard-size", min=1, help="Instances per shard file."),
    second_rope_scenes: float = typer.Option(
        0.0, "--second-rope-scenes", min=0.0, max=1.0,
        help="Fraction of scenes with a second agent's rope tied to the box, as in goal-reaching."),
    keep_other_rope: bool = typer.Option(
        False, "--keep-other-rope",
        help="Keep the second rope in s (by default it is cut out, as the policy does for its nets)."),
    primitive: str = typer.Option(
        "igp", "--primitive",
        help="igp: grasp, pull, let go (the paper's data, for GPN, PPN and DPN); held: each scene starts with "
             "the rope's end in the gripper and only pulls it (DeRi-Bot's data, for PPN and DPN)."),
    cluster: Optional[str] = cluster_option(),
) -> None:
    """Generate (or continue, or extend) a dataset; rerun the same command to resume."""
    if ctx.invoked_subcommand is not None:
        return
    if out is None or instances is None:
        raise UserError("deri datagen needs --out DIR and --instances N (or: deri datagen merge DIR... --out DIR)")
    from app.learning.datagen.generate import generate
    from app.learning.datagen.config import PRIMITIVES, GenerationConfig
    from app.learning.datagen.report import displacements, plot_overview, summary_table

    if primitive not in PRIMITIVES:
        raise UserError(f"unknown --primitive {primitive!r}; valid: {', '.join(PRIMITIVES)}")
    config = GenerationConfig(seed=seed, shard_size=shard_size, actions_per_scene=actions_per_scene,
                              second_rope_scenes=second_rope_scenes, keep_other_rope=keep_other_rope,
                              primitive=primitive)
    with cluster_or_none(cluster, workers) as on:
        report = generate(out, instances, config, workers, shard, num_shards, console, on)
    moved = displacements(out, report.manifest)
    console.print(summary_table(report.manifest, moved, f"dataset {out}", report.rate, report.wall_seconds))
    plot_overview(out, report.manifest, moved, out / "overview.png")
    console.print(f"wrote {out / 'manifest.json'}, {out / 'shards'} and {out / 'overview.png'}", highlight=False)


@datagen_app.command("merge")
def merge_command(
    sources: list[Path] = typer.Argument(..., help="Dataset folders to merge (same config hash)."),
    out: Path = typer.Option(..., "--out", help="Folder for the merged dataset."),
) -> None:
    """Merge shard sets made on several machines (`--shard I --num-shards K`) into one dataset."""
    from app.learning.datagen.report import displacements, summary_table
    from app.learning.datagen.store import merge

    manifest = merge(sources, out)
    console.print(summary_table(manifest, displacements(out, manifest), f"merged dataset {out}"))
    console.print(f"wrote {out / 'manifest.json'} and {len(manifest['shards'])} shard(s)", highlight=False)
