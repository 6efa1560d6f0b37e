"""Benchmark: what `deri run --rrd` costs per step in the fake world (the learned method, two agents).

The same episodes run alternately without a live view and with one writing an .rrd (rounds
interleaved, so that a machine busy with other work slows both alike). Reported per step: the wall
time and the CPU time (every thread of the process) of each, the time spent in the live view's own
calls, wall and CPU (logging is handed to rerun's
writer thread, so this is what the episode loop waits for), the time to finish the file at the end,
and the file's size.
Run: `.venv/bin/python benchmarks/live_view_overhead.py [--episodes N] [--max-steps N] [--rounds N]`.
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from app.control.episode_observer import EpisodeObserver
from app.control.live_view import LiveView
from app.control.runner import claim_run_folder, run_episodes
from app.core.settings import Settings
from app.policy.registry import get_method
from app.recording.rerun_recording import RerunRecording
from app.rig.rig import RigRequest


class Timed(EpisodeObserver):
    """The live view, with the time spent in each of its calls added up."""

    def __init__(self, inner: LiveView):
        self.inner = inner
        self.seconds = 0.0
        self.cpu_seconds = 0.0  # this thread's CPU time: less swayed than wall time by a busy machine

    def _timed(self, name: str, *args) -> None:
        start, cpu = time.perf_counter(), time.thread_time()
        getattr(self.inner, name)(*args)
        self.seconds += time.perf_counter() - start
        self.cpu_seconds += time.thread_time() - cpu

    def episode_begins(self, *a): self._timed("episode_begins", *a)  # noqa: E704
    def observed(self, *a): self._timed("observed", *a)  # noqa: E704
    def decided(self, *a): self._timed("decided", *a)  # noqa: E704
    def human_event(self, *a): self._timed("human_event", *a)  # noqa: E704
    def stepped(self, *a): self._timed("stepped", *a)  # noqa: E704
    def episode_ends(self, *a): self._timed("episode_ends", *a)  # noqa: E704


def one_run(folder: Path, seeds: range, settings: Settings, with_view: bool) -> dict:
    method = get_method("deri-igp-gip", True, "--policy")
    policy = method.policy(settings, additions=method.additions_for(None, None, settings.protocol))
    folder.mkdir(parents=True, exist_ok=True)
    claim_run_folder(folder)
    quiet = Console(file=io.StringIO())
    observer, rrd = None, folder / "view.rrd"
    if with_view:
        observer = Timed(LiveView(RerunRecording(rrd, view=False)))
    start, cpu = time.perf_counter(), time.process_time()
    summary = run_episodes(RigRequest(fake=True, n_agents=2), settings, policy, seeds, folder, quiet,
                           observer=observer)
    closing = 0.0
    if observer is not None:
        t = time.perf_counter()
        observer.inner.close()
        closing = time.perf_counter() - t
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu  # cpu: every thread, rerun's writers too
    steps = sum(e["steps"] for e in summary["episodes"])
    return {"steps": steps, "wall": wall, "cpu": cpu, "in_view": observer.seconds if observer else 0.0,
            "in_view_cpu": observer.cpu_seconds if observer else 0.0, "closing": closing,
            "bytes": rrd.stat().st_size if with_view else 0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--max-steps", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    settings = Settings(max_steps=args.max_steps)
    seeds = range(args.episodes)
    results: dict[bool, list[dict]] = {False: [], True: []}
    console = Console()
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for with_view in (False, True) if r % 2 == 0 else (True, False):
                results[with_view].append(one_run(Path(tmp) / f"r{r}_{int(with_view)}", seeds, settings, with_view))
                console.print(f"round {r + 1}/{args.rounds} {'with' if with_view else 'without'} --rrd: "
                              f"{results[with_view][-1]['steps']} steps in {results[with_view][-1]['wall']:.1f} s")

    def per_step(rows: list[dict], key: str) -> float:
        return statistics.median(row[key] / row["steps"] for row in rows)

    table = Table(title=f"deri run --fake, deri-igp-gip, 2 agents: {args.episodes} episode(s) of at most "
                        f"{args.max_steps} steps, {args.rounds} rounds (medians per step)")
    for col in ("", "wall s/step", "CPU s/step (all threads)", "in the live view ms/step (CPU)",
                "finishing the file ms/step", "rrd MB/step"):
        table.add_column(col, justify="right")
    base, view = per_step(results[False], "wall"), per_step(results[True], "wall")
    base_cpu, view_cpu = per_step(results[False], "cpu"), per_step(results[True], "cpu")
    table.add_row("without --rrd", f"{base:.3f}", f"{base_cpu:.3f}", "-", "-", "-")
    table.add_row("with --rrd", f"{view:.3f}", f"{view_cpu:.3f}", f"{1000 * per_step(results[True], 'in_view'):.1f} "
                  f"({1000 * per_step(results[True], 'in_view_cpu'):.1f})",
                  f"{1000 * per_step(results[True], 'closing'):.1f}", f"{per_step(results[True], 'bytes') / 1e6:.2f}")
    console.print(table)
    console.print(f"overhead of --rrd: {1000 * (view - base):+.0f} ms per step of wall time "
                  f"({100 * (view - base) / base:+.1f} %), of which "
                  f"{1000 * per_step(results[True], 'in_view'):.0f} ms in the live view's calls "
                  f"({1000 * per_step(results[True], 'in_view_cpu'):.0f} ms of CPU); CPU time of the whole "
                  f"process {1000 * (view_cpu - base_cpu):+.0f} ms per step ({100 * (view_cpu - base_cpu) / base_cpu:+.1f} %)")


if __name__ == "__main__":
    main()
