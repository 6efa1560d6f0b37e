"""Turn-taking audit: sessions with the simulated human, checked against its truth.

For each behaviour, N sessions: how often the human acted, how often it interrupted a robot motion,
and the three violations that must stay at zero (a motion started while the human touched the scene,
a motion started sooner than the timeout after a human action, a motion not stopped in time).
Run: `.venv/bin/python benchmarks/turn_taking.py [--sessions 20] [--steps 3] [--timeout 5]`.

`--rig emulator`: the same sessions as `deri run --robot ur5e --camera fake --human camera`: the real
ur-rtde and Robotiq clients against the loopback controller emulator (one per worker, as `deri
sim-controller --robotiq` serves it), the simulated human in the world-following cameras; the
motions are the controller's own record, and the log must account for every human action.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor


from rich.console import Console  # noqa: E402
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn  # noqa: E402
from rich.table import Table  # noqa: E402


def _audit(job):
    from app.core.settings import Settings
    from sim_fakes.turn_audit import audit_episode

    seed, behaviour, steps, timeout = job
    return audit_episode(seed, behaviour, dataclasses.replace(Settings(), max_steps=steps), timeout)


def _audit_on_emulator(job):
    from app.core.settings import Settings
    from sim_fakes.turn_audit import audit_following_episode
    from sim_fakes.ur_controller_process import EmulatorProcess

    seeds, wanted, behaviour, steps, timeout = job
    audits, faults = [], []
    with EmulatorProcess(robotiq=True) as emu:
        for seed in seeds:
            if len(audits) == wanted:
                break
            try:
                audits.append(audit_following_episode(seed, behaviour, dataclasses.replace(Settings(), max_steps=steps),
                                                      timeout, [emu]))
            except Exception as exc:  # noqa: BLE001 - a fault that ends a run (the arm stopped): counted, said
                faults.append(f"{behaviour} seed {seed}: {type(exc).__name__}: {exc}")
                emu.stop()
                emu.start()  # a fresh controller for the next session
    return audits, faults


def emulator_audit(args) -> None:
    behaviours = ("cooperative", "erratic")
    # A session a fault ends (the control script's watchdog on a starved machine) is said, not audited:
    # each worker goes on to further seeds until it has audited its share.
    shares = [len(range(w, args.sessions, args.workers)) for w in range(args.workers)]
    jobs = [(range(w, 3 * args.sessions, args.workers), share, b, args.steps, args.timeout)
            for b in behaviours for w, share in enumerate(shares) if share]
    t0 = time.perf_counter()
    with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn()) as bar, \
            ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        task = bar.add_task("sessions on the emulator", total=len(jobs))
        audits, faults = [], []
        for done, failed in pool.map(_audit_on_emulator, jobs):
            audits.extend(done)
            faults.extend(failed)
            bar.advance(task)
    wall = time.perf_counter() - t0
    table = Table(title=f"UR5e client on the loopback controller, simulated human in the world-following cameras: "
                        f"{args.sessions} sessions per behaviour, {args.steps} robot actions each at most, "
                        f"{args.timeout:g} s timeout ({wall:.0f} s wall)")
    for col in ("behaviour", "human actions", "logged (unaccounted)", "robot motions", "stopped (logged)", "waits",
                "started while active", "started early", "stopped late", "min gap after human (s)",
                "longest stop (s) / allowed", "seen before touching (s, median)"):
        table.add_column(col, justify="right")
    for b in behaviours:
        mine = [a for a in audits if a.behaviour == b]
        gaps = [a.min_gap_after_human_s for a in mine if not math.isnan(a.min_gap_after_human_s)]
        stops = [a.max_stop_s for a in mine if not math.isnan(a.max_stop_s)]
        leads = sorted(a.detection_lead_s for a in mine if not math.isnan(a.detection_lead_s))
        table.add_row(b, str(sum(a.human_actions for a in mine)),
                      f"{sum(a.logged_human_actions for a in mine)} ({sum(a.unaccounted_actions for a in mine)})",
                      str(sum(a.robot_motions for a in mine)),
                      f"{sum(a.stopped_motions for a in mine)} ({sum(a.logged_stops for a in mine)})",
                      str(sum(a.logged_waits for a in mine)), str(sum(a.started_while_active for a in mine)),
                      str(sum(a.early_starts for a in mine)), str(sum(a.late_stops for a in mine)),
                      f"{min(gaps):.2f}" if gaps else "-",
                      f"{max(stops):.2f} / {mine[0].stop_allowance_s:.2f}" if stops else "-",
                      f"{leads[len(leads) // 2]:.2f}" if leads else "-")
    Console(width=200).print(table)
    for line in faults:
        print(f"session ended by a fault (not audited): {line}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sessions", type=int, default=20)
    parser.add_argument("--steps", type=int, default=2, help="robot actions per session at most")
    parser.add_argument("--timeout", type=float, default=5.0, help="human idle timeout (s)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rig", choices=("fake", "emulator"), default="fake",
                        help="the fake world's arms, or the UR5e client against the controller emulator")
    args = parser.parse_args()
    if args.rig == "emulator":
        emulator_audit(args)
        return
    behaviours = ("cooperative", "erratic", "idle")
    jobs = [(seed, b, args.steps, args.timeout) for b in behaviours for seed in range(args.sessions)]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        audits = list(pool.map(_audit, jobs))
    wall = time.perf_counter() - t0
    table = Table(title=f"{args.sessions} sessions per behaviour, {args.steps} robot actions each at most, "
                        f"{args.timeout:g} s timeout ({wall:.0f} s wall)")
    for col in ("behaviour", "human actions", "robot motions", "stopped for the human", "started while active",
                "started early", "stopped late", "min gap after human (s)"):
        table.add_column(col, justify="right")
    for b in behaviours:
        mine = [a for a in audits if a.behaviour == b]
        gaps = [a.min_gap_after_human_s for a in mine if not math.isnan(a.min_gap_after_human_s)]
        table.add_row(b, str(sum(a.human_actions for a in mine)), str(sum(a.robot_motions for a in mine)),
                      str(sum(a.aborted_motions for a in mine)), str(sum(a.started_while_active for a in mine)),
                      str(sum(a.early_starts for a in mine)), str(sum(a.late_stops for a in mine)),
                      f"{min(gaps):.2f}" if gaps else "-")
    Console(width=160).print(table)


if __name__ == "__main__":
    main()
