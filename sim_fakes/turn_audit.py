"""Check turn-taking against the simulated human's truth, for tests and for the benchmark report.

For one fake episode with a simulated partner, from the human's `touching` intervals and every
arm's motion log (simulation time):
- started_while_active: motions that began while the human was touching the scene;
- early_starts: motions that began less than `timeout` after the end of a human action;
- late_stops: motions still going more than STOP_ALLOWANCE after a human action began during them.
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
from app.control.turn_taking import turn_taking_for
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
