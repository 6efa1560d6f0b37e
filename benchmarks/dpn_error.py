"""How far DPN's predicted box lies from where the executed pull really took it, in closed loop.

Reads the event logs a `deri eval` run wrote (DIR/episodes/METHOD/events_*.jsonl): for every executed
pull of a learned method whose grasp held, the chosen candidate's predicted box position against the
box perceived after the pull, both in the world frame, grouped by how the pull was chosen
(app/policy/deri_igp.py: progress within the subgoal region, a set-up, or the least harmful fallback).
The chosen candidate is the one predicted nearest the target, so its error is an optimistic one.
Run: `.venv/bin/python benchmarks/dpn_error.py runs/eval [runs/other ...] [--method deri-igp-gip]`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

KINDS = {"progress": "progress in the region (step 5)", "set-up": "set-up (step 8)",
         "fallback": "least harmful, none predicted nearer"}


def executed_pulls(folder: Path, method: str) -> list[tuple[str, float, float, float]]:
    """(kind, error, observed move, predicted move) in metres, for each held pull in the folder's logs."""
    rows = []
    for path in sorted((folder / "episodes" / method).glob("events_*.jsonl")):
        for line in path.read_text().splitlines():
            event = json.loads(line)
            decision = event.get("decision")
            if event.get("type") != "step" or not decision or not event.get("grasped") or not event.get("observation"):
                continue
            before = np.asarray(decision["box_world"])
            predicted = np.asarray(decision["chosen"]["predicted_world"])
            after = np.asarray(event["observation"]["box_world"])
            kind = "set-up" if decision["set_up"] else "progress" if decision["competed_on_region"] else "fallback"
            rows.append((kind, float(np.linalg.norm(predicted - after)), float(np.linalg.norm(after - before)),
                         float(np.linalg.norm(predicted - before))))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", type=Path, help="deri eval output folders")
    parser.add_argument("--method", default="deri-igp-gip")
    args = parser.parse_args()
    rows = [r for folder in args.folders for r in executed_pulls(folder, args.method)]
    if not rows:
        raise SystemExit(f"no executed {args.method} pulls with a decision in {', '.join(map(str, args.folders))}")
    table = Table(title=f"{args.method}: {len(rows)} executed pulls in {len(args.folders)} evaluation(s)")
    for col in ("chosen as", "pulls", "error median (m)", "error 75th pct (m)", "observed move median (m)",
                "predicted move median (m)"):
        table.add_column(col, justify="right")
    for kind, label in (*KINDS.items(), ("all", "all")):
        mine = np.array([r[1:] for r in rows if kind in ("all", r[0])]).reshape(-1, 3)
        if len(mine):
            error, observed, predicted = mine.T
            table.add_row(label, str(len(mine)), f"{np.median(error):.3f}", f"{np.percentile(error, 75):.3f}",
                          f"{np.median(observed):.3f}", f"{np.median(predicted):.3f}")
    Console(width=160).print(table)


if __name__ == "__main__":
    main()
