"""What `deri sweep` shows: the success rate of every method in every cell (nominal and each shift), as
a rich table, sweep.md and sweep.png (success rate against each shift, with 95 % Wilson intervals)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.table import Table  # noqa: E402


def _rate(m: dict) -> str:
    if not m["episodes_finished"]:
        return "-"
    return f"{100 * m['success_rate']:.0f}% ({m['successes']}/{m['episodes_finished']})"


def _vs_nominal(m: dict) -> str:
    paired = m.get("vs_nominal")
    if paired is None:
        return "-"
    lo, hi = paired["ci95"]
    return f"{100 * paired['difference']:+.0f} ({100 * lo:+.0f} to {100 * hi:+.0f})"


def _title(result: dict) -> str:
    return (f"{result['task']}, protocol {result['protocol']}: {result['episodes_per_cell']} episode(s) per cell "
            f"from seed {result['first_seed']}; SR (successes/finished), and its change from nominal in points "
            "on the same episodes (paired 95% CI)")


def sweep_table(result: dict) -> Table:
    table = Table(title=_title(result))
    table.add_column("shift")
    for key in result["methods"]:
        table.add_column(key, justify="right")
        table.add_column("vs nominal", justify="right")
    for cell in result["cells"]:
        table.add_row(cell["label"], *[v for key in result["methods"]
                                       for v in (_rate(cell["methods"][key]), _vs_nominal(cell["methods"][key]))])
    return table


def sweep_markdown(result: dict) -> str:
    keys = result["methods"]
    head = "| shift | " + " | ".join(f"{k} SR | {k} vs nominal (pts, 95% CI)" for k in keys) + " |"
    lines = [f"# deri sweep: {result['task']}, protocol {result['protocol']}", "", _title(result) + ". "
             f"Seeds {result['first_seed']}..{result['first_seed'] + result['episodes_per_cell'] - 1}, the same in "
             "every cell and for every method. SR intervals: 95 % Wilson; 'vs nominal': Newcombe's paired "
             "interval (method 10).", "", head, "|---|" + "---|---|" * len(keys)]
    for cell in result["cells"]:
        lines.append(f"| {cell['label']} | " + " | ".join(
            f"{_rate(cell['methods'][k])} | {_vs_nominal(cell['methods'][k])}" for k in keys) + " |")
    errors = [f"{cell['label']} {k} {cell['methods'][k]['errors']}" for cell in result["cells"] for k in keys
              if cell["methods"][k]["errors"]]
    if errors:
        lines += ["", "Episodes that ended in an error (counted as failures): " + ", ".join(errors)]
    lines += ["", "What each cell changes:", ""] + [f"- {c['label']}: {c['changes']}" for c in result["cells"]]
    lines += ["", "![success rate against each shift](sweep.png)", ""]
    return "\n".join(lines)


def plot_sweep(result: dict, path: Path) -> None:
    """Success rate (with its 95 % interval) per cell, one marker per method, its nominal rate dashed."""
    keys, cells = result["methods"], result["cells"]
    x = np.arange(len(cells))
    fig, ax = plt.subplots(figsize=(max(7.0, 0.65 * len(cells) + 2.5), 4.6))
    width = 0.7 / max(len(keys), 1)
    for i, key in enumerate(keys):
        colour = f"C{i}"
        rates = [c["methods"][key]["success_rate"] for c in cells]
        shown = [r is not None for r in rates]
        xs = x[shown] + (i - (len(keys) - 1) / 2) * width
        ys = np.array([100 * r for r in rates if r is not None])
        cis = [c["methods"][key]["success_ci95"] for c, s in zip(cells, shown) if s]
        err = np.array([[y - 100 * lo for y, (lo, _) in zip(ys, cis)], [100 * hi - y for y, (_, hi) in zip(ys, cis)]])
        ax.errorbar(xs, ys, yerr=err if len(ys) else None, fmt="o", color=colour, capsize=3, label=key)
        if rates[0] is not None:
            ax.axhline(100 * rates[0], color=colour, linestyle="--", linewidth=0.8, alpha=0.6)
    ax.set_xticks(x, [c["label"].replace(",", ",\n") for c in cells], rotation=55, ha="right", fontsize=7)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(-3, 103)
    ax.set_title(f"{result['task']}: success rate against each shift, {result['episodes_per_cell']} episode(s) a cell "
                 "(dashed: nominal)", fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_sweep_report(result: dict, out: Path) -> None:
    (out / "sweep.md").write_text(sweep_markdown(result))
    plot_sweep(result, out / "sweep.png")
