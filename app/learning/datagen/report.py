"""What a dataset holds, for people: the final table of `deri datagen` and `overview.png`.

The PNG shows a few instances as the networks get them (d, s with the grasp, r) and the hindsight
label DPN learns (the S-RPM window of the box before, with a blob where the box went), plus how far
the boxes moved over the whole dataset.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on lab servers or CI
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.table import Table  # noqa: E402

from app.learning.datagen.store import SPLIT_NAMES, read_shard_arrays  # noqa: E402
from app.perception.maps import MapConfig, SRPMWindow  # noqa: E402

EXAMPLES = 4
MEASURES = ("scenes", "second-rope scenes", "grasped", "moved", "sim_seconds", "cpu_seconds")  # the other stats: why scenes ended


def displacements(folder: Path, manifest: dict) -> np.ndarray:
    """True horizontal box displacement of every instance (m)."""
    out = []
    for entry in manifest["shards"]:
        a = read_shard_arrays(folder / entry["file"], ("box_before_true", "box_after_true"))
        out.append(np.linalg.norm((a["box_after_true"] - a["box_before_true"])[:, :2], axis=1))
    return np.concatenate(out) if out else np.zeros(0)


def summary_table(manifest: dict, moved: np.ndarray, title: str, rate: float | None = None,
                  wall_seconds: float | None = None) -> Table:
    stats = Counter()
    for per_shard in manifest["stats"].values():
        stats.update(per_shard)
    n = sum(e["instances"] for e in manifest["shards"])
    planned = -(-manifest["instances_planned"] // manifest["config"]["shard_size"])
    table = Table(title=title)
    table.add_column("measure")
    table.add_column("value", justify="right")
    table.add_row("shards done / planned", f"{len(manifest['shards'])} / {planned}")
    table.add_row("instances (train / validation / test)",
                  f"{n} ({' / '.join(str(manifest['counts'][s]) for s in SPLIT_NAMES)})")
    if n:
        held = manifest["config"].get("primitive") == "held"  # the end was in the gripper from the start
        table.add_row("rope end still held" if held else "grasped", f"{stats['grasped']} ({100 * stats['grasped'] / n:.1f}%)")
        table.add_row("box moved > 5 cm", f"{stats['moved']} ({100 * stats['moved'] / n:.1f}%)")
        big = moved[moved > 0.05]
        if len(big):
            table.add_row("box displacement when moved (median, 90th pct)",
                          f"{np.median(big):.3f} m, {np.percentile(big, 90):.3f} m")
        table.add_row("scenes (instances per scene)", f"{stats['scenes']} ({n / max(stats['scenes'], 1):.2f})")
        if stats["second-rope scenes"]:
            table.add_row("scenes with a second rope on the box", str(stats["second-rope scenes"]))
        table.add_row("simulated time per instance", f"{stats['sim_seconds'] / n:.2f} s")
        table.add_row("CPU time per instance (one worker)", f"{stats['cpu_seconds'] / n:.3f} s")
    ended = ", ".join(f"{k} {v}" for k, v in sorted(stats.items()) if k not in MEASURES and v)
    table.add_row("scenes ended early / actions dropped", ended or "none")
    if rate is not None:
        table.add_row("this run: rate", f"{rate:.2f} instances/s over {wall_seconds:.0f} s")
    table.add_row("config hash, software", f"{manifest['config_hash']}, deri {manifest['software_version']}")
    return table


def plot_overview(folder: Path, manifest: dict, moved: np.ndarray, path: Path) -> None:
    if not manifest["shards"]:
        return
    entry = manifest["shards"][0]
    a = read_shard_arrays(folder / entry["file"])
    cfg = manifest["config"]["map_config"]
    map_config = MapConfig(**cfg)
    shift = np.linalg.norm((a["box_after_true"] - a["box_before_true"])[:, :2], axis=1)
    order = np.argsort(-shift)  # the instances whose box moved most show what the labels look like
    picks = order[:EXAMPLES]
    fig, axes = plt.subplots(len(picks) + 1, 4, figsize=(11, 2.7 * (len(picks) + 1)))
    axes = np.atleast_2d(axes)
    for row, k in enumerate(picks):
        gr, gc = a["grasp_pixel"][k]
        window = SRPMWindow(a["box_before"][k, :2], map_config)
        panels = (
            (a["depth"][k].astype(np.float32), "viridis", f"#{a['instance_id'][k]} d (m)"),
            (a["labels"][k], "tab10", "s, grasp x"),
            (a["reach"][k], "gray", "r"),
            (window.blob(a["box_after"][k, :2]), "magma", f"p label: box moved {shift[k]:.2f} m"),
        )
        for col, (img, cmap, title) in enumerate(panels):
            ax = axes[row, col]
            ax.imshow(img, cmap=cmap, vmin=0 if cmap == "tab10" else None, vmax=9 if cmap == "tab10" else None)
            ax.set_title(title, fontsize=8)
            ax.set_xticks([])
            ax.set_yticks([])
            if col < 3:
                ax.plot(gc, gr, "x", color="red" if a["grasped"][k] else "white", markersize=7, mew=2)
        if window.contains(a["pull_base"][k, :2])[0]:
            pull = window.to_pixel(a["pull_base"][k, :2])[0]
            axes[row, 3].plot(pull[1], pull[0], "+", color="cyan", markersize=8, mew=2)
    ax = axes[-1, 0]
    ax.hist(moved, bins=40, color="tab:green")
    ax.set_title(f"true box displacement, all {len(moved)} instances (m)", fontsize=8)
    for ax in axes[-1, 1:]:
        ax.axis("off")
    fig.suptitle(f"{folder.name}: examples from {entry['file']} (x grasp, red if held; + pull point in p)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
