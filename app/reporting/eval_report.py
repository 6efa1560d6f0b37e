"""What `deri eval` shows: the rich table, eval.md beside the paper's figures, and the PNG plots.

The paper's figures are those of Wang & Qureshi, "DeRi-IGP: Learning to Manipulate Rigid Objects Using
Deformable Linear Objects via Iterative Grasp-Pull", IEEE RA-L 2025: Table I (goal-reaching), Table II
(fixed-position) and Section V-D1 (distant acquisition: 10 of 10 in simulation, no SO/FO/SC given).
Their TDA and G-TDA read the simulator's state, so our `tda-oracle` and `g-tda-oracle` are their
counterparts; our `tda` and `g-tda` (perceived state) are compared against the same rows.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.table import Table  # noqa: E402

# method -> (the paper's name, SR, (SO mean, std), (FO mean, std), (SC mean, std)); None: not reported
_TABLE_I = {
    "deri-igp-gip": ("DeRi-IGP-GIP", 0.86, (0.139, 0.087), (0.147, 0.088), (4.320, 2.485)),
    "deri-igp-lgp": ("DeRi-IGP-LGP", 0.88, (0.130, 0.071), (0.215, 0.197), (6.12, 2.233)),
    "deri-igp-ns": ("DeRi-IGP-NS", 0.48, (0.247, 0.160), (0.291, 0.178), (3.540, 2.022)),
    "deri-igp-rg": ("DeRi-IGP-RG", 0.78, (0.151, 0.097), (0.177, 0.123), (4.16, 1.943)),
    "tda": ("TDA", 0.72, (0.179, 0.145), (0.193, 0.152), (4.38, 1.896)),
    "g-tda": ("G-TDA", 0.72, (0.203, 0.194), (0.230, 0.248), (5.26, 2.827)),
}
_TABLE_I["tda-oracle"] = _TABLE_I["tda"]
_TABLE_I["g-tda-oracle"] = _TABLE_I["g-tda"]
PROTOCOL_TEXT = {
    "paper": "Section V-C as written: no method may stop early",
    "settle": "every method may end the episode inside the success distance, the learned ones by their settle "
              "rule, the others when their perceived distance is inside it",
}
PAPER = {
    "goal-reaching": ("Table I, 50 episodes", _TABLE_I),
    "fixed-position": ("Table II", {
        "deri-igp-gip": ("DeRi-IGP-GIP", 0.70, (0.186, 0.126), (0.202, 0.131), (5.620, 2.630)),
        "deri-bot": ("DeRi-Bot", 0.32, (0.260, 0.179), (0.269, 0.184), (5.400, 1.822)),
    }),
    "distant-acquisition": ("Section V-D1, 10 episodes", {
        "deri-igp-gip": ("DeRi-IGP", 1.0, None, None, None),
    }),
}


def plus_minus(mean: float | None, std: float | None, digits: int = 3) -> str:
    if mean is None or (isinstance(mean, float) and math.isnan(mean)):
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _row(m: dict) -> list[str]:
    sr = m["success_rate"]
    n = m["episodes_finished"]
    wins = sum(e["success"] for e in m["episodes"])
    return [("-" if sr is None or sr != sr else f"{100 * sr:.0f}%") + f" ({wins}/{n})",
            _interval(m.get("success_ci95")), _paired(m.get("paired_vs_first")),
            plus_minus(m["shortest_offset_mean"], m["shortest_offset_std"]),
            plus_minus(m["final_offset_mean"], m["final_offset_std"]), plus_minus(m["step_cost_mean"], m["step_cost_std"], 2)]


def _interval(ci: list[float] | None) -> str:
    return "-" if ci is None else f"{100 * ci[0]:.0f}-{100 * ci[1]:.0f}%"


def _paired(paired: dict | None) -> str:
    """The success-rate difference from the first method listed, on the same episodes, with its interval."""
    if paired is None:
        return "-"
    lo, hi = paired["ci95"]
    return f"{100 * paired['difference']:+.0f} ({100 * lo:+.0f} to {100 * hi:+.0f})"


def paper_row(task: str, method: str) -> list[str] | None:
    """The paper's figures beside the paper's methods (deri-igp-paper-*) and the baselines; ours, with
    our additions, are not the paper's method and get none."""
    if method.startswith("deri-igp-paper-"):
        method = "deri-igp-" + method.removeprefix("deri-igp-paper-")
    elif method.startswith("deri-igp-"):
        return None
    entry = PAPER.get(task, ("", {}))[1].get(method)
    if entry is None:
        return None
    name, sr, so, fo, sc = entry
    cell = lambda v, d=3: "-" if v is None else plus_minus(v[0], v[1], d)  # noqa: E731
    return [name, f"{100 * sr:.0f}%", cell(so), cell(fo), cell(sc, 2)]


def results_table(summary: dict) -> Table:
    table = Table(title=f"{summary['task']}, protocol {summary.get('protocol', 'paper')}{_shifted(summary)}: "
                        f"{summary['episodes_requested']} episode(s) from seed "
                        f"{summary['first_seed']}; SO, FO, SC over successes (mean ± std)")
    for col in ("method", "SR", "SR 95% CI", "vs first (pts, 95% CI)", "SO (m)", "FO (m)", "SC (steps)", "paper SR"):
        table.add_column(col, justify="right")
    for name, m in summary["methods"].items():
        paper = paper_row(summary["task"], name)
        table.add_row(name, *_row(m), paper[1] if paper else "-")
    return table


def _shifted(summary: dict) -> str:
    """The reality-gap shift every episode ran under (sim_fakes/shifts.py), when there was one."""
    return f", shift {summary['shift']}" if summary.get("shift") else ""


def _markdown(summary: dict) -> str:
    source = PAPER.get(summary["task"], ("-", {}))[0]
    lines = [f"# deri eval: {summary['task']}, protocol {summary.get('protocol', 'paper')}{_shifted(summary)}", "",
             f"{summary['task_summary']}. Protocol {summary.get('protocol', 'paper')} "
             f"({PROTOCOL_TEXT.get(summary.get('protocol', 'paper'), '')}). "
             f"{summary['episodes_requested']} episode(s), seeds "
             f"{summary['first_seed']}..{summary['first_seed'] + summary['episodes_requested'] - 1}, the same for "
             f"every method; success below {summary['success_distance']} m. SR over all finished episodes; "
             "SO, FO and SC are mean ± std over the successful ones, as in the paper. The SR interval is the 95 % "
             "Wilson score interval; 'vs first' is the difference in points from the first method listed on the "
             "episodes both finished, with its paired 95 % interval (Newcombe's method 10).", "",
             "| method | SR | SR 95% CI | vs first (pts, 95% CI) | SO (m) | FO (m) | SC (steps) | paper | paper SR "
             "| paper SO | paper FO | paper SC |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, m in summary["methods"].items():
        paper = paper_row(summary["task"], name) or ["-"] * 5
        lines.append("| " + " | ".join([name, *_row(m), *paper]) + " |")
    errors = {n: m["errors"] for n, m in summary["methods"].items() if m["errors"]}
    lines += ["", f"Paper figures: Wang & Qureshi, DeRi-IGP, IEEE RA-L 2025, {source}. The paper's TDA and "
              "G-TDA used the simulator's state (Section V-C1): `tda-oracle` and `g-tda-oracle` are their "
              "counterparts; `tda` and `g-tda` decide on what the cameras perceive.", ""]
    if errors:
        lines += ["Episodes that ended in an error (counted as failures): "
                  + ", ".join(f"{n} {k}" for n, k in errors.items()), ""]
    reasons = {n: _reasons(m) for n, m in summary["methods"].items()}
    lines += ["Why episodes ended:", ""] + [f"- {n}: {r}" for n, r in reasons.items()]
    lines += ["", "![success rate](eval_success.png)", "", "![offsets](eval_offsets.png)", ""]
    return "\n".join(lines)


def _reasons(m: dict) -> str:
    counts: dict[str, int] = {}
    for e in m["episodes"]:
        key = e["reason"].split(":")[0] if e["reason"] else "?"
        counts[key] = counts.get(key, 0) + 1
    return ", ".join(f"{k} {v}" for k, v in sorted(counts.items(), key=lambda kv: -kv[1])) or "-"


def _plot_success(summary: dict, path: Path) -> None:
    names = list(summary["methods"])
    ours = [summary["methods"][n]["success_rate"] for n in names]
    ours = [0.0 if v is None or v != v else v for v in ours]
    paper = [(paper_row(summary["task"], n) or [None, None])[1] for n in names]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5, 1.3 * len(names)), 4))
    cis = [summary["methods"][n].get("success_ci95") or [v, v] for n, v in zip(names, ours)]
    errors = np.array([[100 * (v - lo) for (lo, _), v in zip(cis, ours)],
                       [100 * (hi - v) for (_, hi), v in zip(cis, ours)]])
    # A 0 % bar gets a sliver of height so that it shows; the interval and n say what was measured.
    ax.bar(x - 0.2, [max(100 * v, 0.8) for v in ours], 0.4, label="ours (95% CI)", color="tab:blue",
           yerr=errors, capsize=3, ecolor="black")
    for xi, n in zip(x, names):
        ax.text(xi - 0.2, 1.5, f"n={summary['methods'][n]['episodes_finished']}", ha="center", fontsize=7,
                color="white" if ours[names.index(n)] > 0.1 else "black")
    ax.bar(x + 0.2, [float(p.rstrip("%")) if p else 0.0 for p in paper], 0.4, label="paper", color="tab:gray")
    for xi, p in zip(x, paper):
        if p is None:
            ax.text(xi + 0.2, 1, "n/a", ha="center", fontsize=7)
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("success rate (%)")
    ax.set_ylim(0, 108)
    ax.set_title(f"{summary['task']} ({summary.get('protocol', 'paper')} protocol): success rate, {summary['episodes_requested']} episode(s)")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_offsets(summary: dict, path: Path) -> None:
    names = list(summary["methods"])
    fig, axes = plt.subplots(1, 2, figsize=(max(8, 2.2 * len(names)), 4), sharey=True)
    for ax, key, title in ((axes[0], "shortest_offset", "shortest offset"), (axes[1], "final_offset", "final offset")):
        for i, name in enumerate(names):
            eps = summary["methods"][name]["episodes"]
            values = [e[key] for e in eps if e[key] is not None and e[key] == e[key]]
            wins = [e[key] is not None and e["success"] for e in eps if e[key] is not None and e[key] == e[key]]
            jitter = np.random.default_rng(i).uniform(-0.15, 0.15, len(values))
            ax.scatter(i + jitter, values, c=["tab:green" if w else "tab:red" for w in wins], s=12, alpha=0.7)
            if values:
                ax.boxplot(values, positions=[i], widths=0.5, showfliers=False)
        ax.axhline(summary["success_distance"], color="black", linestyle="--", linewidth=1, label="success")
        ax.set_xticks(range(len(names)), names, rotation=20)
        ax.set_title(f"{title} (green: success)")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("box to target (m)")
    axes[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_report(summary: dict, out: Path) -> None:
    (out / "eval.md").write_text(_markdown(summary))
    _plot_success(summary, out / "eval_success.png")
    _plot_offsets(summary, out / "eval_offsets.png")
