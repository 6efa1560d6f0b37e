"""Check turn-taking against the simulated human's truth, for tests and for the benchmark report.

For one fake episode with a simulated partner (audit_episode), or one episode of the real UR5e
client against the loopback controller emulator with the simulated partner in the world-following
cameras (audit_following_episode), from the human's `touching` intervals and every arm's motion log
(the fake arm's, or the emulated controller's own):
- started_while_active: motions that began while the human was touching the scene;
- early_starts: motions that began less than `timeout` after the end of a human action;
- late_stops: motions still going more than the stop allowance (the watch's poll period plus the
  braking time, and on the emulator the loop's latency) after a human action began during them;
- on the emulator also whether the log accounts for every human action, and its stops and waits.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

from app.control.episode import run_episode
from app.recording.event_log import EventLog
from app.policy.tda import TensionDriven
from app.rig.rig import RigRequest
from app.rig.devices import open_episode
from app.control.turn_taking import WATCH_PERIOD_S, turn_taking_for
from app.core.settings import Settings
from sim_fakes.arm import ABORT_POLL_PERIOD


@dataclass(frozen=True)
class TurnAudit:
    seed: int
    behaviour: str
    human_actions: int
    robot_motions: int
    robot_steps: int
    aborted_motions: int
    started_while_active: int
    early_starts: int
    late_stops: int
    min_gap_after_human_s: float  # shortest time from a human action's end to a robot motion's start


def audit_episode(seed: int, behaviour: str, settings: Settings, timeout: float) -> TurnAudit:
    request = RigRequest(fake=True, human="sim", human_behaviour=behaviour)
    policy = TensionDriven(settings.grasp_height, settings.pull_height, settings.reach_margin)
    with tempfile.TemporaryDirectory() as tmp, EventLog(Path(tmp) / "events.jsonl") as log:
        with open_episode(request, settings, seed) as rig:
            result = run_episode(rig, policy, settings, seed, log, turns=turn_taking_for(rig, request, timeout))
            end_time = rig.clock.now()
            human = rig.truth.human
            motions = [m for agent in rig.agents for m in agent.arm.motions]
    touching = [(a, min(b, end_time)) for a, b in human.touching]
    stop_allowance = ABORT_POLL_PERIOD + settings.max_speed / settings.max_acceleration + 0.05
    started_active = sum(any(a <= s <= b for a, b in touching) for s, _, _ in motions)
    gaps = [s - b for s, _, _ in motions for _, b in touching if b <= s]
    early = sum(g < timeout - 1e-6 for g in gaps)
    late = sum(1 for s, e, _ in motions for a, _ in touching if s < a < e and e - a > stop_allowance)
    return TurnAudit(
        seed=seed, behaviour=behaviour, human_actions=len(touching), robot_motions=len(motions),
        robot_steps=result.steps, aborted_motions=sum(aborted for _, _, aborted in motions),
        started_while_active=started_active, early_starts=early, late_stops=late,
        min_gap_after_human_s=min(gaps) if gaps else float("nan"),
    )


# ---- the same audit with the real ur-rtde client against the loopback controller emulator ----------

STOP_BRAKING_DECELERATION = 2.0  # m/s^2, the UR5e adapter's stopL (app/hardware/ur5e/arm.py UR5eConfig)
# A look at the cameras renders and segments every monitor view, and stopL goes over RTDE to the
# emulator's 500 Hz loop: the audit allows this much beyond the watch period and the braking.
LOOP_LATENCY_S = 0.1
ACCOUNT_BEFORE_S = 3.0  # the glove comes into view up to this long before it touches the scene
UNWATCHED_TAIL_S = 0.5  # actions starting this close to the episode's end may not have been seen yet


@dataclass(frozen=True)
class FollowingAudit:
    seed: int
    behaviour: str
    human_actions: int  # the simulated human's actions (touching the scene), the truth
    in_view_s: float  # how long the glove was in some camera's view
    logged_human_actions: int  # "human" events in the episode's log
    unaccounted_actions: int  # truth actions no logged human event covers
    robot_motions: int  # motions of the emulated arms (the controller's own record)
    robot_steps: int
    stopped_motions: int  # motions the controller was told to stop
    logged_stops: int  # "human_stop" events in the log
    logged_waits: int  # "turn_wait" events in the log
    started_while_active: int
    early_starts: int
    late_stops: int
    started_in_view: int  # motions begun while some sliver of the glove or forearm was in a view (not a rule)
    min_gap_after_human_s: float  # shortest time from a human action's end to a robot motion's start
    max_stop_s: float  # longest time from the glove coming into view to rest, for motions under way then
    stop_allowance_s: float
    detection_lead_s: float  # median time the log saw each action before it touched the scene
    wall_s: float


def audit_following_episode(seed: int, behaviour: str, settings: Settings, timeout: float, emulators: list,
                            mode: str = "camera") -> FollowingAudit:
    """One episode of `deri run --robot ur5e --camera fake --human camera`: the UR5e adapter and the
    Robotiq client against `emulators` (sim_fakes.ur_controller_process.EmulatorProcess, robotiq=True,
    one per agent), the simulated human in the world-following cameras; checked against the human's
    touching intervals (mapped to rig time by the clock's timeline) and the controllers' motion record."""
    import json
    import math
    import time

    from app.rig.rig import AgentSpec

    agents = tuple(AgentSpec(f"agent{i}", emu.host) for i, emu in enumerate(emulators))
    request = RigRequest(fake=False, robot="ur5e", camera="fake", n_agents=len(agents), agents=agents,
                         human=mode, human_behaviour=behaviour)
    policy = TensionDriven(settings.grasp_height, settings.pull_height, settings.reach_margin)
    before = [len(emu.state()["motions"]) for emu in emulators]
    t_wall = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "events.jsonl"
        with EventLog(path) as log, open_episode(request, settings, seed) as rig:
            result = run_episode(rig, policy, settings, seed, log, turns=turn_taking_for(rig, request, timeout))
            end_time = rig.clock.now()
            timeline = rig.clock.timeline
            human = rig.truth.human

            def in_rig_time(intervals):
                return [(timeline.rig_time(a), min(timeline.rig_time(b), end_time) if math.isfinite(b) else end_time)
                        for a, b in intervals]

            touching = in_rig_time(human.touching)
            active = _merged(touching + in_rig_time(human.in_view))
        events = [json.loads(line) for line in path.read_text().splitlines()]
    wall = time.perf_counter() - t_wall
    motions = []  # (start, end, stop commanded) in rig time
    for emu, skip in zip(emulators, before):
        for m in emu.state()["motions"][skip:]:
            end = m["end"] if m["end"] is not None else timeline.t0 + end_time
            motions.append((m["start"] - timeline.t0, end - timeline.t0, m["stop_commanded"] is not None))
    logged = [(e["start"], e["end"]) for e in events if e["type"] == "human"]
    allowance = WATCH_PERIOD_S + settings.max_speed / STOP_BRAKING_DECELERATION + LOOP_LATENCY_S
    # Acting: touching the scene (as in the fake world's audit). A motion under way must stop from the
    # moment any point of the glove or forearm enters a camera's field of view, the stricter start.
    started_active = sum(any(a <= s <= b for a, b in touching) for s, _, _ in motions)
    started_in_view = sum(any(a <= s <= b for a, b in active) for s, _, _ in motions)
    gaps = [s - b for s, _, _ in motions for _, b in touching if b <= s]
    stops = [e - a for s, e, _ in motions for a, _ in active if s < a < e]
    watched_until = max([e for _, e, _ in motions] + [e.get("end", 0.0) for e in events if e["type"] == "turn_wait"])
    seen = [a for a, b in touching if a < watched_until - UNWATCHED_TAIL_S]
    covered = [any(ls - 1e-6 <= b and le >= a - ACCOUNT_BEFORE_S for ls, le in logged)
               for a, b in touching if a < watched_until - UNWATCHED_TAIL_S]
    leads = sorted(a - min((ls for ls, le in logged if le >= a - ACCOUNT_BEFORE_S and ls <= b), default=a)
                   for a, b in touching if a < watched_until - UNWATCHED_TAIL_S)
    return FollowingAudit(
        seed=seed, behaviour=behaviour, human_actions=len(seen), in_view_s=sum(b - a for a, b in active),
        logged_human_actions=len(logged),
        unaccounted_actions=sum(not c for c in covered), robot_motions=len(motions), robot_steps=result.steps,
        stopped_motions=sum(stopped for _, _, stopped in motions),
        logged_stops=sum(e["type"] == "human_stop" for e in events),
        logged_waits=sum(e["type"] == "turn_wait" for e in events),
        started_while_active=started_active, early_starts=sum(g < timeout - 1e-6 for g in gaps),
        late_stops=sum(s > allowance for s in stops), started_in_view=started_in_view,
        min_gap_after_human_s=min(gaps) if gaps else float("nan"),
        max_stop_s=max(stops) if stops else float("nan"), stop_allowance_s=allowance,
        detection_lead_s=leads[len(leads) // 2] if leads else float("nan"), wall_s=wall,
    )


def _merged(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]
