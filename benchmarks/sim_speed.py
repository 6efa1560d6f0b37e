"""Benchmark: how fast the default two-agent fake world simulates, and what one IGP step costs.

Pinned to one core. Reports (1) the real-time factor of physics alone, at rest and during IGP
steps; (2) the wall time of a standard IGP step: observe with both cameras (render + perception),
grasp the rope, lift, pull 0.5 m, release, retreat and settle; (3) the same for the steps TDA
chooses (its pulls are as long as the object-to-target distance, up to the reach). Run:
`make bench` or `.venv/bin/python benchmarks/sim_speed.py [--episodes N]`.

Each figure comes twice: from the wall clock, and from the process's CPU time, which is what the
wall clock would read on an idle core (on a machine shared with other jobs the two differ).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
from rich.console import Console
from rich.table import Table

from app.control.episode import observe
from app.control.igp import execute_igp, retreat
from app.core.settings import Settings
from app.perception.segmentation import ColourThresholds
from app.policy.base import IGPAction
from app.policy.tda import TensionDriven
from app.rig.devices import open_episode
from app.rig.rig import RigRequest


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
    wall = _Figures()
    cpu = _Figures()
    for seed in range(args.episodes):
        with open_episode(RigRequest(fake=True, n_agents=2), settings, seed) as rig:
            world = rig.clock.world
            t = _clocks()
            rig.clock.sleep(5.0)
            for figures, seconds in zip((wall, cpu), _since(t)):
                figures.rest.append(5.0 / seconds)
            for agent in rig.agents:
                retreat(agent.arm, settings)
            standard = _standard_step(rig, policy, settings, thresholds)
            if standard is not None:
                wall.standard.append(standard[0])
                cpu.standard.append(standard[1])
            for _ in range(args.steps):
                t0 = _clocks()
                obs = observe(rig, settings, thresholds)
                t1 = _clocks()
                action = policy.decide(obs)
                if action is None:
                    break
                sim0 = world.time
                agent = rig.agents[action.agent]
                execute_igp(agent.arm, agent.gripper, rig.clock, action, settings)
                for figures, observing, stepping, acting in zip((wall, cpu), _since(t0, t1), _since(t0), _since(t1)):
                    figures.observe.append(observing)
                    figures.step.append(stepping)
                    figures.igp.append((world.time - sim0) / acting)
    table = Table(title="fake world, default two agents, one core")
    table.add_column("measure")
    table.add_column("median (wall)", justify="right")
    table.add_column("min / max (wall)", justify="right")
    table.add_column("median (CPU)", justify="right")
    table.add_column("n", justify="right")

    def row(name, attr, unit, digits=2):
        values, cpu_values = getattr(wall, attr), getattr(cpu, attr)
        if not values:
            return
        table.add_row(name, f"{statistics.median(values):.{digits}f}{unit}",
                      f"{min(values):.{digits}f} / {max(values):.{digits}f}",
                      f"{statistics.median(cpu_values):.{digits}f}{unit}", str(len(values)))

    row("physics at rest, x real time", "rest", "x", 1)
    row("physics during IGP steps, x real time", "igp", "x", 1)
    row("observe: 2 renders + perception (s)", "observe", " s", 3)
    row("standard IGP step, 0.5 m pull, incl. observing (s)", "standard", " s", 3)
    row("TDA's IGP steps incl. observing (s)", "step", " s", 3)
    Console().print(table)


class _Figures:
    def __init__(self):
        self.rest, self.igp, self.observe, self.standard, self.step = [], [], [], [], []


def _clocks() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float], end: tuple[float, float] | None = None) -> tuple[float, float]:
    """(wall, CPU) seconds from start to end (now when end is None)."""
    end = end or _clocks()
    return end[0] - start[0], end[1] - start[1]


def _standard_step(rig, policy, settings, thresholds) -> tuple[float, float] | None:
    """(wall, CPU) time of observe + grasp where TDA would + lift + a 0.5 m pull towards the base."""
    t0 = _clocks()
    obs = observe(rig, settings, thresholds)
    action = policy.decide(obs)
    if action is None:
        return None
    lifted = action.pull_path[0]
    toward_base = np.append(-lifted[:2] / np.linalg.norm(lifted[:2]), 0.0)
    pull = settings.workspace.clip_segment(lifted, lifted + 0.5 * toward_base)
    agent = rig.agents[action.agent]
    execute_igp(agent.arm, agent.gripper, rig.clock, IGPAction(action.agent, action.grasp, (lifted, pull)),
                settings)
    return _since(t0)


if __name__ == "__main__":
    main()
