"""The live view (`deri run --view`, `--rrd FILE`): what each agent sees, what the policy weighed and
chose, where the box went and when the human partner acted, on one timeline, as a Rerun recording.

An EpisodeObserver: run_episode tells it what happens; it turns observations, decisions and step
records into plain data for app/recording/rerun_recording.py. Every policy shows its chosen pull, the
cameras, the segmentation and the box path; the learned policy (a DeRi-IGP Decision in
`policy.last_decision`) also its five maps, GPN's grasp map, every candidate pull and DPN's predicted
outcomes. The shared timeline `step` counts over the whole run (a tick per episode start and per step
done), so episodes follow one another; `episode`, `episode_step` (the steps done, or for a decision the
step it is for) and `clock` (the rig's time) are set alongside.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.control.episode_observer import EpisodeObserver
from app.core.episode_result import EpisodeResult, StepRecord
from app.policy.base import IGPAction, Observation, Policy
from app.policy.deri_igp.decision import Decision
from app.recording.rerun_recording import RerunRecording
from app.rig.rig import Rig


class LiveView(EpisodeObserver):
    def __init__(self, recording: RerunRecording):
        self.recording = recording
        self.tick = -1  # the run's `step` timeline: one tick per episode start and per step done
        self.episode_step, self.clock_s = 0, 0.0
        self.seed = 0
        self.target = np.zeros(2)
        self.box_path: list[list[float]] = []

    def episode_begins(self, seed: int, rig: Rig) -> None:
        self.seed = seed
        self.target = np.asarray(rig.target_world, dtype=float)
        self.box_path = []
        if self.tick < 0:
            self.recording.layout(len(rig.agents))
        self.tick += 1
        self._at(0, rig.clock.now())
        self.recording.clear_episode()
        for i, agent in enumerate(rig.agents):
            self.recording.agent_frame(i, agent.calibration.T_world_base, agent.calibration.T_base_cam)
            self.recording.no_candidates(i)
        self.recording.note(f"episode {seed} begins: {len(rig.agents)} agent(s), target "
                            f"({self.target[0]:+.2f}, {self.target[1]:+.2f})")

    def observed(self, obs: Observation, step: int, clock_s: float) -> None:
        self._at(step, clock_s)
        for i, a in enumerate(obs.agents):
            if a.frame is not None:
                self.recording.camera(i, a.frame.rgb, a.frame.depth_m, a.labels, a.frame.intrinsics.matrix())
        if not self.box_path and obs.box_world is not None:
            self.box_path.append(np.asarray(obs.box_world, dtype=float).tolist())
        self.recording.scene(self.target, self.box_path)

    def decided(self, obs: Observation, action: IGPAction | None, policy: Policy, step: int) -> None:
        self._at(step, self.clock_s)  # episode_step: the step this decision is for
        decision = getattr(policy, "last_decision", None)
        if isinstance(decision, Decision):
            self._decision(obs, decision, chosen=action is not None)
        if action is None:
            self.recording.note(f"episode {self.seed} step {step}: no action", level="WARN")
            return
        agent = obs.agents[action.agent]
        start = action.grasp if action.grasp is not None else agent.tcp_base  # DeRi-Bot: the held end
        path = [agent.to_world(np.asarray(p, dtype=float)) for p in ([start] if start is not None else [])]
        path += [agent.to_world(np.asarray(p, dtype=float)) for p in action.pull_path]
        self.recording.chosen_pull(action.agent, np.array(path), f"episode {self.seed} step {step}: "
                                   f"agent {action.agent}")

    def _decision(self, obs: Observation, decision: Decision, chosen: bool) -> None:
        """The learned policy's maps and candidates, per agent; the chosen candidate red (none when it
        declined to act)."""
        index = decision.chosen if chosen else None
        for a in decision.agents:
            m = a.maps
            self.recording.maps(a.agent, m.depth, m.labels, m.reach, m.rpm, m.srpm, a.grasp_probabilities,
                                a.grasp_pixel)
            mine = [k for k, c in enumerate(decision.candidates) if c.agent == a.agent]
            if not mine:
                self.recording.no_candidates(a.agent)
                continue
            cands = [decision.candidates[k] for k in mine]
            running = np.array([np.isfinite(c.score) for c in cands])
            own = mine.index(index) if index in mine else None
            self.recording.candidates(a.agent, np.array([c.start_base for c in cands]),
                                      np.array([c.pull_base for c in cands]), np.array([c.score for c in cands]),
                                      running, own)
            goal = m.window.to_pixel(a.subgoal.point[None])[0]
            self.recording.srpm_marks(a.agent, m.window.to_pixel(np.array([c.pull_base[:2] for c in cands])),
                                      np.array([c.predicted_rc for c in cands]), running, own, m.window.box_pixel,
                                      goal)
        running = np.array([np.isfinite(c.score) for c in decision.candidates])
        self.recording.predicted_outcomes(np.array([c.predicted_world for c in decision.candidates]), running,
                                          index)

    def human_event(self, event: dict) -> None:
        kind = event.get("type")
        if kind == "human":
            self.recording.human_activity(float(event["start"]), float(event["end"]), list(event.get("reasons", [])))
        elif kind == "turn_wait":
            self.recording.robots_waiting(float(event["start"]), float(event["end"]), bool(event.get("gave_up")))
        elif kind == "human_stop":
            self.recording.note(f"agent {event.get('agent')} stopped for the human: seen at "
                                f"{float(event['detected']):.2f} s, at rest at {float(event['at_rest']):.2f} s",
                                level="WARN")
        self.recording.at(self.tick, self.seed, self.episode_step, self.clock_s)  # back to the step's time

    def stepped(self, record: StepRecord) -> None:
        if len(self.box_path) <= 1:  # the first point from where the step measured it (the truth in the fake world)
            self.box_path = [list(record.box_before)]
        self.box_path.append(list(record.box_after))
        self.tick += 1
        self._at(record.step, record.time)
        outcome = ("refused: " + record.refused if record.refused else "stopped for the human" if record.aborted
                   else "pulled" if record.grasped else "missed the rope")
        self.recording.note(f"episode {self.seed} step {record.step}: agent {record.agent} {outcome}; box to "
                            f"target {record.distance:.3f} m")  # the scene follows with the next observation

    def episode_ends(self, result: EpisodeResult) -> None:
        self.recording.note(f"episode {result.seed}: {'success' if result.success else 'failure'} after "
                            f"{result.steps} steps ({result.reason}), final offset {result.final_offset:.3f} m")

    def close(self) -> str | None:
        """Finish the recording; None, or the line that says its file is incomplete."""
        return self.recording.close()

    def _at(self, episode_step: int, clock_s: float) -> None:
        self.episode_step, self.clock_s = episode_step, clock_s
        self.recording.at(self.tick, self.seed, episode_step, clock_s)


def open_live_view(view: bool, rrd: Path | None) -> LiveView | None:
    """The live view a run asked for (None: neither --view nor --rrd). Its `recording.notice` is the
    line to show when --view found no viewer; the file is written regardless."""
    if not view and rrd is None:
        return None
    return LiveView(RerunRecording(rrd, view))


def session_rrd(folder: Path) -> Path:
    """Where a study session's run saves its view: view.rrd beside its log, and a resumed run, which
    must not overwrite the first attempt's, view-2.rrd, view-3.rrd, ..."""
    path, n = folder / "view.rrd", 1
    while path.exists():
        n += 1
        path = folder / f"view-{n}.rrd"
    return path
