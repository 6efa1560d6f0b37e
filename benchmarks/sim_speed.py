"""Benchmark: how fast the default two-agent fake world simulates, and what one IGP step costs.

Pinned to one core. Reports (1) the real-time factor of physics alone, at rest and during IGP
steps, and (2) the wall time of whole IGP steps: observe with both cameras (render + perception),
decide (TDA), grasp, pull, release, retreat and settle. Run: `make bench` or
`.venv/bin/python benchmarks/sim_speed.py [--episodes N]`.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from app.episode import observe  # noqa: E402
from app.igp import execute_igp, retreat  # noqa: E402
from app.perception.segmentation import ColourThresholds  # noqa: E402
from app.policy.tda import TensionDriven  # noqa: E402
from app.rig import RigRequest, open_episode  # noqa: E402
from app.settings import Settings  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=5)
    parser.add_argument("--steps", type=int, default=4, help="IGP steps per episode")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    settings = Settings()
    policy = TensionDriven(settings.grasp_height, settings.pull_height, settings.reach_margin)
    thresholds = ColourThresholds()
    rest_factors, igp_factors, step_walls, observe_walls = [], [], [], []
    for seed in range(args.episodes):
        with open_episode(RigRequest(fake=True, n_agents=2), settings, seed) as rig:
            world = rig.clock.world
            t = time.perf_counter()
            rig.clock.sleep(5.0)
            rest_factors.append(5.0 / (time.perf_counter() - t))
            for agent in rig.agents:
                retreat(agent.arm, settings)
            for _ in range(args.steps):
                t0 = time.perf_counter()
                obs = observe(rig, settings, thresholds)
                t1 = time.perf_counter()
                action = policy.decide(obs)
                if action is None:
                    break
                sim0 = world.time
                agent = rig.agents[action.agent]
                execute_igp(agent.arm, agent.gripper, rig.clock, action, settings)
                t2 = time.perf_counter()
                observe_walls.append(t1 - t0)
                step_walls.append(t2 - t0)
                igp_factors.append((world.time - sim0) / (t2 - t1))
    table = Table(title="fake world, default two agents, one core")
    table.add_column("measure")
    table.add_column("median", justify="right")
    table.add_column("min / max", justify="right")
    table.add_column("n", justify="right")

    def row(name, values, unit, digits=2):
        table.add_row(name, f"{statistics.median(values):.{digits}f}{unit}",
                      f"{min(values):.{digits}f} / {max(values):.{digits}f}", str(len(values)))

    row("physics at rest, x real time", rest_factors, "x", 1)
    row("physics during IGP steps, x real time", igp_factors, "x", 1)
    row("observe: 2 renders + perception (s)", observe_walls, " s", 3)
    row("one IGP step incl. observing (s)", step_walls, " s", 3)
    Console().print(table)


if __name__ == "__main__":
    main()
