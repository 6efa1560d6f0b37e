"""Benchmark: one full DeRi-IGP decision for two agents at the cpu preset (goal: <= 100 ms median).

A decision here is what happens between the cameras' frames and the action: perception of both
frames (observe(): perceive + the full-resolution labels), then the policy (subgoal, maps, GPN for both
agents, PPN for both, m = 10 samples each and 22 DPN evaluations in one batch, selection). Rendering
the fake cameras is not part of it: the frames are read once and replayed. Weights do not change the
cost, so without shipped models (models/cpu) randomly initialised cpu-preset ones are used.
The nets run where the policy runs them: onnxruntime where the models have their .onnx files, else
torch; `--torch` makes them all run in torch, for comparison.
Wall and CPU time are both reported: on a shared machine the wall time measures the neighbours too.
Run: `.venv/bin/python benchmarks/decision_speed.py [--repeats N] [--models DIR] [--method NAME] [--torch]`.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path


import numpy as np  # noqa: E402
import torch  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from app.policy.registry import DEFAULT_MODELS
from app.control.episode import observe  # noqa: E402
from app.control.igp import retreat  # noqa: E402
from app.perception.segmentation import ColourThresholds  # noqa: E402
from app.policy.nets.checkpoints import load_models, save_untrained_models  # noqa: E402
from app.policy.deri_igp import DECISION_THREADS, make_policy  # noqa: E402
from app.policy.nets.threads import cpu_threads  # noqa: E402
from app.rig.rig import RigRequest  # noqa: E402
from app.rig.devices import open_episode
from app.core.settings import Settings  # noqa: E402


class FrameReplay:
    """Gives back one recorded frame, so the benchmark times perception, not rendering."""

    def __init__(self, frame):
        self.frame = frame

    def read(self):
        return self.frame


class Timed:
    def __init__(self, call):
        self.call, self.seconds = call, 0.0

    def __call__(self, batch):
        t = time.perf_counter()
        out = self.call(batch)
        self.seconds += time.perf_counter() - t
        return out


def measure(rig, settings, policy, repeats: int) -> dict[str, list[float]]:
    thresholds = ColourThresholds()
    nets = {name: Timed(getattr(policy.models, name))
            for name in ("grasp_probabilities", "pull_points", "outcome_maps")}
    for name, timed in nets.items():
        setattr(policy.models, name, timed)
    out = {k: [] for k in ("total", "cpu", "perception", "policy", "gpn", "ppn", "dpn", "rest")}
    for i in range(repeats + 3):  # 3 warm-up decisions
        for timed in nets.values():
            timed.seconds = 0.0
        c0, t0 = time.process_time(), time.perf_counter()
        obs = observe(rig, settings, thresholds)
        t1 = time.perf_counter()
        action = policy.decide(obs)
        c2, t2 = time.process_time(), time.perf_counter()
        if action is None or len(policy.last_decision.candidates) != 22:
            raise SystemExit("the benchmark scene must give both agents a full set of candidates")
        if i < 3:
            continue
        gpn, ppn, dpn = (nets[n].seconds for n in ("grasp_probabilities", "pull_points", "outcome_maps"))
        for key, value in (("total", t2 - t0), ("cpu", c2 - c0), ("perception", t1 - t0), ("policy", t2 - t1), ("gpn", gpn),
                           ("ppn", ppn), ("dpn", dpn), ("rest", t2 - t1 - gpn - ppn - dpn)):
            out[key].append(1000 * value)
    return out


def cpu_model() -> str:
    """The processor's name, so that figures from different machines are not compared unawares (the
    same decision took 74 ms median on one 2-core machine of this project and 205-263 ms on another,
    both with torch; with onnxruntime 119-128 ms on the second, and up to 214 ms in its slow phases)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "processor unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--models", type=Path, default=DEFAULT_MODELS)
    parser.add_argument("--method", default="deri-igp-gip")
    parser.add_argument("--torch", action="store_true", help="run every net in torch, not onnxruntime")
    args = parser.parse_args()
    settings = Settings()
    console = Console(width=150)
    with tempfile.TemporaryDirectory() as tmp:
        models = args.models if (args.models / "gpn.pt").is_file() else save_untrained_models(Path(tmp))
        console.print(f"models: {models}" + (" (random cpu-preset weights)" if models != args.models else ""))
        rig = open_episode(RigRequest(fake=True, n_agents=2), settings, seed=3)
        cameras = [agent.camera for agent in rig.agents]
        try:
            for agent in rig.agents:
                retreat(agent.arm, settings)
            for agent in rig.agents:
                agent.camera = FrameReplay(agent.camera.read())
            table = Table(title=f"one {args.method} decision, two agents, 22 DPN candidates (ms)")
            for column in ("threads", "nets run in", "median total", "p90 total", "CPU time", "perception", "policy", "GPN",
                           "PPN", "DPN", "maps, subgoal, sampling, selection"):
                table.add_column(column, justify="right")
            default_threads = torch.get_num_threads()
            for threads in sorted({min(cpu_threads(), DECISION_THREADS), 1}, reverse=True):
                policy = make_policy(args.method, settings, models)
                if args.torch:  # make_policy gives torch one thread: here it gets the row's
                    torch.set_num_threads(threads)
                    policy.models.onnx.clear()
                else:
                    policy.models = load_models(models, threads=threads)
                runtimes = ", ".join(sorted({policy.models.runtime(net) for net in ("gpn", "ppn", "dpn")}))
                t = measure(rig, settings, policy, args.repeats)
                med = {k: statistics.median(v) for k, v in t.items()}
                table.add_row(str(threads), runtimes, f"{med['total']:.1f}", f"{np.percentile(t['total'], 90):.1f}",
                              *(f"{med[k]:.1f}" for k in ("cpu", "perception", "policy", "gpn", "ppn", "dpn", "rest")))
                console.print(f"decision_ms_median threads={threads}: {med['total']:.1f} wall, {med['cpu']:.1f} CPU")
            torch.set_num_threads(default_threads)
        finally:
            for agent, camera in zip(rig.agents, cameras):
                agent.camera = camera
            rig.close()
    console.print(table)
    console.print(f"goal: <= 100 ms median; {os.cpu_count()} CPUs ({cpu_model()}), load average "
                  f"{os.getloadavg()[0]:.1f}. The first row's threads are what `deri run` decides with here. Other "
                  "work on the machine slows the wall times; with one thread the CPU time is about what a "
                  "decision takes on an otherwise idle machine")


if __name__ == "__main__":
    main()
