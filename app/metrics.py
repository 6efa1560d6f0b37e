"""The paper's four metrics (Section V-B): SR, SO, FO, SC.

As the paper reports them, SO, FO and SC are mean and standard deviation over the successful
episodes only; SR is over all of them.
"""

from __future__ import annotations

import numpy as np

from app.episode import EpisodeResult


def _mean_std(values: list[float]) -> tuple[float, float]:
    if not values:
        return float("nan"), float("nan")
    a = np.asarray(values, dtype=float)
    return float(a.mean()), float(a.std())


def summarise(results: list[EpisodeResult]) -> dict:
    wins = [r for r in results if r.success]
    so = _mean_std([r.shortest_offset for r in wins])
    fo = _mean_std([r.final_offset for r in wins])
    sc = _mean_std([float(r.steps) for r in wins])
    return {
        "success_rate": len(wins) / len(results) if results else float("nan"),
        "shortest_offset_mean": so[0],
        "shortest_offset_std": so[1],
        "final_offset_mean": fo[0],
        "final_offset_std": fo[1],
        "step_cost_mean": sc[0],
        "step_cost_std": sc[1],
        "metrics_over": "successful episodes (as in the paper); success_rate over all",
        "episodes": [
            {
                "seed": r.seed,
                "success": r.success,
                "shortest_offset": r.shortest_offset,
                "final_offset": r.final_offset,
                "steps": r.steps,
                "reason": r.reason,
            }
            for r in results
        ],
    }
