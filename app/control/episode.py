"""One goal-reaching episode: observe, decide, execute the IGP primitive, check termination; repeat.

The same loop drives the fakes and the hardware. Decisions and termination use only what the
cameras perceive; where a simulator knows the truth, metrics and plots use it instead.
"""

from __future__ import annotations

from contextlib import nullcontext
from typing import Callable

import numpy as np

from app.recording.event_log import EventLog
from app.core.frames import Frame
from app.hardware.interfaces import ArmFault, MotionAborted, ProtectiveStop
from app.hardware.motion_guard import PoseRefused

from app.control.episode_observer import EpisodeObserver
from app.control.igp import no_status, retreat
from app.control.operator import OPERATOR_DECLINED, OperatorControl, OperatorDeclined
from app.perception.geometry import transform
from app.perception.segmentation import ColourThresholds
from app.perception.state import perceive
from app.policy.base import AgentObservation, IGPAction, Observation, Policy
from app.control.primitives import execute_action
from app.rig.rig import Rig
from app.core.settings import Settings
from app.control.termination import (
    HUMAN_KEPT_ACTING, NO_ACTION, OBJECT_OUT_OF_VIEW, SETTLED, STEP_LIMIT, AgentStatus, check_termination,
)
from app.control.turn_taking import HumanKeptActing, TurnTaking
from app.core.episode_result import EpisodeResult, StepRecord


FrameSink = Callable[[int, Frame], None]  # (agent index, frame): e.g. a study session's frame store


def observe(rig: Rig, settings: Settings, thresholds: ColourThresholds, sink: FrameSink | None = None) -> Observation:
    agents, seen = [], []
    for i, agent in enumerate(rig.agents):
        frame = agent.camera.read()
        if sink is not None:
            sink(i, frame)
        view = perceive(frame, agent.calibration, thresholds)
        agents.append(AgentObservation(view, agent.calibration.T_world_base, settings.workspace, frame, view.labels,
                                       agent.calibration, agent.arm.tcp_pose()[:3, 3].copy(), agent.rope_length_m))
        if view.box_base is not None:
            p = transform(agent.calibration.T_world_base, view.box_base[None])[0]
            seen.append((view.box_pixels, p[:2]))
    box = None
    if seen:  # weight each agent's estimate by how many pixels it saw the box with
        weights = np.array([w for w, _ in seen], dtype=float)
        box = np.average(np.array([p for _, p in seen]), axis=0, weights=weights)
    return Observation(agents, box, np.asarray(rig.target_world, dtype=float))


def _summary(obs: Observation) -> dict:
    """What the robots perceived, in a line: the fused box position and each agent's rope."""
    return {
        "box_world": obs.box_world.tolist() if obs.box_world is not None else None,
        "rope_visible": [a.view.rope_visible for a in obs.agents],
        "rope_points": [len(a.view.rope_points_base) for a in obs.agents],
    }


def _box_xy(rig: Rig, obs: Observation) -> np.ndarray | None:
    if rig.truth is not None:
        return rig.truth.box_position()[:2].copy()
    return obs.box_world


def _ropes_world(rig: Rig, obs: Observation) -> list[list[list[float]]]:
    if rig.truth is not None:
        return [rig.truth.rope_points(i)[:, :2].tolist() for i in range(len(rig.agents))]
    return [transform(a.T_world_base, a.view.rope_points_base)[:, :2].tolist() for a in obs.agents]


def _begin_turn(rig: Rig, settings: Settings, turns: TurnTaking | None, log: EventLog, seed: int) -> bool:
    """Wait for the robots' turn (when a human partner takes part), then bring every arm out of the
    cameras' view. False when the human interrupted the retreat: the turn is theirs again."""
    if turns is not None:
        turns.wait_for_turn()  # its human actions and the wait go to the log (TurnTaking.attach)
    try:
        for i, agent in enumerate(rig.agents):
            with _watched(agent.arm, turns, i):
                retreat(agent.arm, settings)
    except MotionAborted:
        return False
    return True


def _watched(arm, turns: TurnTaking | None, agent: int):
    return turns.watch(arm, agent) if turns is not None else nullcontext()


def run_episode(
    rig: Rig,
    policy: Policy,
    settings: Settings,
    seed: int,
    log: EventLog,
    thresholds: ColourThresholds | None = None,
    turns: TurnTaking | None = None,
    frames: Callable[[int], FrameSink] | None = None,
    box_may_be_unseen: bool = False,
    observer: EpisodeObserver | None = None,
    operator: OperatorControl | None = None,
) -> EpisodeResult:
    """One episode; with `turns`, every robot action waits for the human partner's idle timeout.
    `frames(step)` gives where the frames seen after that step go (step 0: before the first).
    `box_may_be_unseen` (distant-acquisition): while a rope is seen, an unseen box does not end it.
    `observer` is told each observation, decision, human event and step as it happens (the live view).
    `operator` (on the rig): the ready pose first, each step's plan drawn and asked, its status line."""
    watcher = observer or EpisodeObserver()
    sink = frames or (lambda step: None)
    thresholds = thresholds or ColourThresholds()
    target = np.asarray(rig.target_world, dtype=float)
    if turns is not None:  # every human action, wait and stop into this episode's log
        def human_event(event: dict) -> None:
            log.write({"type": event["type"], "episode_seed": seed, **event})
            watcher.human_event(event)
        turns.attach(human_event)
    if operator is not None:
        operator.attach(rig, log, seed)
        operator.begin_episode(rig, turns)  # every arm to its ready pose, from wherever it rests
    for i, agent in enumerate(rig.agents):  # arms start out of the cameras' view, but for one holding its rope's end
        if operator is not None and not operator.moves:
            break  # a plan-only run moves nothing
        if not agent.gripper.is_grasping():
            try:
                with _watched(agent.arm, turns, i):
                    retreat(agent.arm, settings)
            except MotionAborted:
                pass  # the human acts: the first turn's wait comes before any other motion
    policy.begin_episode(rig.truth)
    watcher.episode_begins(seed, rig)
    obs = observe(rig, settings, thresholds, sink(0))
    watcher.observed(obs, 0, rig.clock.now())
    box = _box_xy(rig, obs)
    result = EpisodeResult(
        seed=seed, success=False, shortest_offset=np.nan, final_offset=np.nan, steps=0, reason="",
        target=target.tolist(),
        agents_xy_yaw=[
            [*a.calibration.T_world_base[:2, 3], float(np.arctan2(a.calibration.T_world_base[1, 0],
                                                                  a.calibration.T_world_base[0, 0]))]
            for a in rig.agents
        ],
        ropes_start=_ropes_world(rig, obs),
    )
    true_distances = [float(np.linalg.norm(box - target))] if box is not None else []
    result.box_path.append(box.tolist() if box is not None else [np.nan, np.nan])
    perceived = [float(np.linalg.norm(obs.box_world - target))] if obs.box_world is not None else []
    reason = None if obs.box_world is not None or box_may_be_unseen else OBJECT_OUT_OF_VIEW
    while reason is None:
        if result.steps >= settings.max_steps:
            reason = STEP_LIMIT
            break
        if turns is not None:
            try:
                if not _begin_turn(rig, settings, turns, log, seed):
                    continue
            except HumanKeptActing:
                reason = HUMAN_KEPT_ACTING
                break
            obs = observe(rig, settings, thresholds)  # the human may have moved things
            watcher.observed(obs, result.steps, rig.clock.now())
            if obs.box_world is None:
                reason = OBJECT_OUT_OF_VIEW
                break
        inside = bool(perceived) and perceived[-1] < settings.success_distance
        if settings.protocol == "settle" and inside and not policy.settles:
            reason = SETTLED  # the protocol's stop, for a policy without its own rule (the baselines)
            break
        action = policy.decide(obs)
        watcher.decided(obs, action, policy, result.steps + 1)
        if action is None:
            reason = SETTLED if inside and settings.protocol == "settle" else NO_ACTION
            if (decision := policy.explain()) is not None:  # why there was none (DeRi-IGP: all predicted worse)
                log.write({"type": "no-action", "episode_seed": seed, "step": result.steps + 1, "decision": decision})
            break
        if operator is not None and (ended := operator.review(rig, obs, action, result.steps + 1)) is not None:
            reason = ended  # plan only, or the operator said no: nothing of this step moved
            break
        try:
            record = _execute(rig, action, settings, obs, result.steps + 1, turns, log, seed,
                              operator.status(action.agent, rig.agents[action.agent].name) if operator else no_status)
        except OperatorDeclined as exc:  # under --confirm motion: the arm is at rest where the last motion ended
            rig.agents[action.agent].gripper.open()  # a rope it holds is let go
            log.write({"type": "operator_declined", "episode_seed": seed, "step": result.steps + 1,
                       "agent": action.agent, "time": rig.clock.now(), "message": str(exc)})
            reason = OPERATOR_DECLINED
            break
        finally:
            if operator is not None:
                operator.step_done()
        result.steps += 1
        obs = observe(rig, settings, thresholds, sink(result.steps))
        box_after = _box_xy(rig, obs)
        record.box_after = box_after.tolist() if box_after is not None else [np.nan, np.nan]
        if box_after is not None:
            true_distances.append(float(np.linalg.norm(box_after - target)))
            record.distance = true_distances[-1]
        result.box_path.append(record.box_after)
        result.records.append(record)
        log.write({"type": "step", "episode_seed": seed, "actor": f"robot {record.agent}", **record.__dict__,
                   "target": target.tolist(), "observation": _summary(obs),
                   **({"decision": decision} if (decision := policy.explain()) is not None else {})})
        watcher.stepped(record)
        watcher.observed(obs, result.steps, rig.clock.now())
        if obs.box_world is None:
            if box_may_be_unseen and any(a.view.rope_visible for a in obs.agents):
                continue  # beyond the camera's depth range; the rope still leads to it
            reason = OBJECT_OUT_OF_VIEW
            break
        perceived.append(float(np.linalg.norm(obs.box_world - target)))
        statuses = [AgentStatus(a.view.own_rope_visible, a.base_xy_world) for a in obs.agents]
        reason = check_termination(perceived, statuses, obs.box_world, target, settings.stop_distance,
                                   settings.patience, settings.increase_tolerance)
    result.reason = reason
    if turns is not None:
        turns.finish()
    result.ropes_end = _ropes_world(rig, obs)
    if true_distances:
        result.shortest_offset = min(true_distances)
        result.final_offset = true_distances[-1]
        result.success = bool(result.final_offset < settings.success_distance)
    log.write({"type": "episode", "seed": seed, "success": result.success, "reason": reason,
               "steps": result.steps, "shortest_offset": result.shortest_offset,
               "final_offset": result.final_offset})
    watcher.episode_ends(result)
    return result


def _execute(rig: Rig, action: IGPAction, settings: Settings, obs: Observation, step: int,
             turns: TurnTaking | None, log: EventLog, seed: int, status=no_status) -> StepRecord:
    agent = rig.agents[action.agent]
    before = _box_xy(rig, obs)
    held_at = agent.arm.tcp_pose()[:3, 3]  # where a held rope end starts (DeRi-Bot's pulls)
    world = obs.agents[action.agent]
    refused = None
    grasped = aborted = False
    stops = 0
    while True:
        try:
            with _watched(agent.arm, turns, action.agent):
                grasped = execute_action(agent.arm, agent.gripper, rig.clock, action, settings, status).grasped
        except MotionAborted:  # the human took over: let go of the rope, stay still, hand the turn back
            aborted = True
            agent.gripper.open()
        except PoseRefused as exc:  # the step is lost, the episode goes on; the arm is already stopped
            refused = str(exc)
            agent.arm.stop()
            agent.gripper.open()
            retreat(agent.arm, settings)
        except ProtectiveStop as exc:  # the arm is at rest; the operator decides whether it goes on
            stops += 1
            _log_fault(log, seed, step, action.agent, rig, "protective_stop", exc)
            _clear_protective_stop(rig, agent, settings, log, seed, step, action.agent)
            continue  # the step again, from the start
        except ArmFault as exc:  # emergency stop, lost connection, stopped program: the run ends
            _log_fault(log, seed, step, action.agent, rig, "arm_fault", exc)
            raise
        break
    return StepRecord(
        step=step,
        time=rig.clock.now(),
        agent=action.agent,
        grasp_world=world.to_world(action.grasp if action.grasp is not None else held_at).tolist(),
        pull_world=[world.to_world(p).tolist() for p in action.pull_path],
        grasped=grasped,
        refused=refused,
        aborted=aborted,
        box_before=before.tolist() if before is not None else [np.nan, np.nan],
        box_after=[np.nan, np.nan],
        distance=np.nan,
        protective_stops=stops,
    )


def _log_fault(log: EventLog, seed: int, step: int, agent: int, rig: Rig, kind: str, exc: Exception) -> None:
    log.write({"type": kind, "episode_seed": seed, "step": step, "agent": agent, "time": rig.clock.now(),
               "error": type(exc).__name__, "message": str(exc)})


def _clear_protective_stop(rig: Rig, agent, settings: Settings, log: EventLog, seed: int, step: int,
                           index: int) -> None:
    """Unlock through the dashboard, not sooner than 5 s after the stop and only on the operator's
    explicit yes (rig.confirm); then let go of the rope and retreat, ready to retry. A refusal, or no
    operator to ask, ends the run: an unattended rig never unlocks itself."""
    event = {"episode_seed": seed, "step": step, "agent": index}
    if not agent.arm.clear_protective_stop(rig.confirm):
        log.write({"type": "protective_stop_kept", **event, "time": rig.clock.now()})
        raise ProtectiveStop(f"protective stop on agent {agent.name} not cleared: the operator did not confirm "
                             "the unlock; the run ends here, everything logged so far is kept")
    log.write({"type": "protective_stop_cleared", **event, "time": rig.clock.now()})
    agent.gripper.open()
    retreat(agent.arm, settings)
