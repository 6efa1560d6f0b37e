"""The operator's control over a run on UR5e arms: what is asked before the arms move, and what is said
while they do.

- `confirm` "step": before each step its plan (grasp, pull path, where the rope is let go) is drawn over
  the camera image the decision was made from (a PNG, its path said) and given in the agent's base
  frame, then asked y/n. "motion": every motion is asked, as the motion guard admits it (its `approve`
  hook: the guard stays the one place every motion passes, and a move it refuses is never asked).
  "off": nothing is asked; it must be asked for.
- `plan_only`: perceive and decide on the live cameras, draw and say the plan, never move.
- The ready pose: each episode on the rig first brings every arm to its ready pose by a joint move
  (asked under step and motion) from wherever it rests, UR's home pose included.
- Between episodes: "reset the scene, then press Enter" (not for a simulated scene, or when skipped).
- A status line during each step: approach, descend, close, pull with its progress, release, retreat.

An answer other than y or n repeats the question. "n" ends the episode (nothing more moves in it);
the end of input ends the run with one line (NoAnswer): nothing more moves.
"""

from __future__ import annotations

from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path
from typing import Callable, ContextManager

import numpy as np

from app.control.igp import Status
from app.core.errors import UserError
from app.hardware.interfaces import MotionAborted
from app.hardware.motion_guard import PoseRefused
from app.policy.base import IGPAction, Observation
from app.recording.event_log import EventLog
from app.reporting.plan_overlay import draw_plan
from app.rig.rig import Rig

CONFIRM_MODES = ("step", "motion", "off")
OPERATOR_DECLINED = "operator-declined"  # an episode's end: the operator answered n
PLAN_ONLY = "plan-only"  # an episode's end: the plan was drawn and said, nothing moved
READY_JOINT_SPEED = np.radians(30.0)  # rad/s of the leading joint; the guard lowers it to keep the tool's cap
AT_READY_RAD = np.radians(0.5)  # an arm this close to its ready pose, joint by joint, is there already
PHASES = ("approach", "descend", "close", "pull", "release", "retreat")


class NoAnswer(UserError):
    """The end of input (stdin closed) at an operator's question: nothing more moves; the run ends."""


class OperatorDeclined(UserError):
    """The operator answered n: the motion asked about is not made, nor the rest of its step. Inside a
    step the episode ends there; elsewhere (an arm's retreat between steps) the run ends with this line."""


class StepDisplay:
    """Where the status line goes; this one shows nothing. `paused()` keeps it out of the way of a question."""

    def show(self, text: str, fraction: float | None) -> None:
        pass

    def clear(self) -> None:
        pass

    def paused(self) -> ContextManager:
        return nullcontext()


class OperatorControl:
    """The questions and the status line of one run. `ask(prompt)` reads one answer (None at the end
    of input), `say(text)` prints a line; `ready_q[i]`: agent i's ready joints (rad), None: none."""

    def __init__(self, ask: Callable[[str], str | None], say: Callable[[str], None], confirm: str = "step",
                 plan_only: bool = False, ready_q: list[np.ndarray | None] | None = None,
                 reset_pause: bool = True, plans: Path | None = None):
        if confirm not in CONFIRM_MODES:
            raise UserError(f"--confirm {confirm!r}: say step, motion or off")
        self.ask, self.say = ask, say
        self.confirm, self.plan_only, self.reset_pause = confirm, plan_only, reset_pause
        self.ready_q = ready_q or []
        self.plans = plans
        self.display = StepDisplay()
        self._log: EventLog | None = None
        self._seed = 0
        self._step = 0
        self._phase: dict[int, str] = {}

    @property
    def moves(self) -> bool:
        """Whether the arms move at all (not in a plan-only run)."""
        return not self.plan_only

    # --- questions ---------------------------------------------------------------------------------
    def _asking(self) -> ContextManager:
        """The status display out of the way while a question waits (a human partner's key signal lets go
        of the terminal by itself while anything reads a line from stdin: app/control/human_activity.py)."""
        return self.display.paused()

    def yes_no(self, question: str, what: str, ended: str) -> bool:
        """Ask until the answer is y or n; the end of input is NoAnswer naming `what` was asked and
        `ended` (what that leaves: "nothing moved")."""
        with self._asking():
            while True:
                answer = self.ask(f"{question} [y/n] ")
                if answer is None:
                    self._note("end of input", what)
                    raise NoAnswer(f"end of input (stdin is closed) at {what}: {ended}; the run ends here, "
                                   "everything logged so far is kept")
                word = answer.strip().lower()
                if word in ("y", "yes", "n", "no"):
                    self._note("yes" if word.startswith("y") else "no", what)
                    return word.startswith("y")
                self.say(f"answer y or n (not {answer.strip()!r})")

    def _note(self, answer: str, what: str) -> None:
        if self._log is not None:
            self._log.write({"type": "operator", "episode_seed": self._seed, "step": self._step, "asked": what,
                             "answer": answer})

    # --- an episode --------------------------------------------------------------------------------
    def attach(self, rig: Rig, log: EventLog, seed: int) -> None:
        """This episode's rig and log. Under `motion` every arm's guard asks before each motion it admits."""
        self._log, self._seed, self._step, self._phase = log, seed, 0, {}
        for i, agent in enumerate(rig.agents):
            approve = self._approver(i, agent.name) if self.confirm == "motion" else None
            if self.plan_only:
                approve = _never_in_plan_only
            agent.arm.guard = replace(agent.arm.guard, approve=approve)

    def _approver(self, index: int, name: str) -> Callable[[str], None]:
        def approve(motion: str) -> None:
            phase = self._phase.get(index, "moving")
            where = f"step {self._step}" if self._step else "the episode's start"
            if not self.yes_no(f"{name}, {where}, {phase}: {motion}?", f"the confirmation of {name}'s {phase} at {where}",
                               "this motion was not made"):
                raise OperatorDeclined(f"the operator declined {name}'s {phase} at {where}: it stays where it is")
        return approve

    def begin_episode(self, rig: Rig, turns=None) -> None:
        """Bring every arm to its ready pose by a joint move, asked first (step, motion), unless it is
        there already; in a plan-only run nothing moves. With a human partner (`turns`, a TurnTaking)
        the move waits for the robots' turn and stops when the partner acts, then goes on at the next turn."""
        if self.plan_only:
            self.say("plan only: the arms do not move; each episode's plan is drawn and said")
            return
        for i, agent in enumerate(rig.agents):
            ready = self.ready_q[i] if i < len(self.ready_q) else None
            if ready is None or not hasattr(agent.arm, "move_joints"):
                continue
            q = np.asarray(agent.arm.joint_positions(), dtype=float)
            if np.max(np.abs(np.arctan2(np.sin(q - ready), np.cos(q - ready)))) < AT_READY_RAD:
                continue
            self._phase[i] = "ready pose"
            guard = agent.arm.guard
            if self.confirm == "step":  # one question for this move, put once the guard has admitted it
                agent.arm.guard = replace(guard, approve=self._approver(i, agent.name))
            try:
                self._move_on_the_robots_turn(agent, i, ready, turns)
            except PoseRefused as exc:
                raise UserError(f"{agent.name} cannot go to its ready pose from where it stands: {exc}; nothing "
                                "moved (bring it closer with the pendant, or set ready_joints_deg in the rig "
                                "config)") from None
            except OperatorDeclined:
                raise UserError(f"the move of {agent.name} to its ready pose was not confirmed: nothing moved; "
                                "the run ends here") from None
            finally:
                agent.arm.guard = guard
            if self._log is not None:
                self._log.write({"type": "ready_pose", "episode_seed": self._seed, "agent": i,
                                 "from_deg": np.degrees(q).round(2).tolist(),
                                 "to_deg": np.degrees(ready).round(2).tolist()})
            self.say(f"{agent.name} at its ready pose ({_degrees(ready)} deg)")
        self._phase = {}

    def _move_on_the_robots_turn(self, agent, index: int, ready: np.ndarray, turns) -> None:
        if turns is None:
            agent.arm.move_joints(ready, READY_JOINT_SPEED)
            return
        from app.control.turn_taking import HumanKeptActing

        while True:
            try:
                turns.wait_for_turn()
                with turns.watch(agent.arm, index):
                    agent.arm.move_joints(ready, READY_JOINT_SPEED)
                return
            except MotionAborted:
                self.say(f"{agent.name} stopped on its way to the ready pose for the human partner; it goes on "
                         "at the robots' next turn")
            except HumanKeptActing:
                raise UserError(f"the human partner kept acting: {agent.name} did not reach its ready pose; the "
                                "run ends here, everything logged so far is kept") from None

    def review(self, rig: Rig, obs: Observation, action: IGPAction, step: int) -> str | None:
        """Before step `step`: draw its plan, say it in the base frame, and ask (step). None: go on;
        else why the episode ends here (PLAN_ONLY, OPERATOR_DECLINED)."""
        self._step = step
        agent = rig.agents[action.agent]
        view = obs.agents[action.agent]
        grasp = None if action.grasp is None else np.asarray(action.grasp, dtype=float)
        pull = [np.asarray(p, dtype=float) for p in action.pull_path]
        path_text = " -> ".join(_xyz(p) for p in pull)
        told = (f"step {step}, {agent.name}: grasp at {_xyz(grasp)} m, pull {path_text} m, let go at the last"
                if grasp is not None else f"step {step}, {agent.name}: pull the held rope end {path_text} m")
        told += f" ({agent.name}'s base frame)"
        drawn = None
        if self.plans is not None:
            caption = [f"episode {self._seed}, step {step}, {agent.name} (its base frame, m)",
                       ("grasp " + _xyz(grasp) + ", then " if grasp is not None else "the held rope end, ") +
                       f"pull {path_text}", "green ring: the grasp; magenta arrows: the pull, to where it lets go"]
            drawn = draw_plan(view.frame, agent.calibration.T_base_cam, grasp, pull, caption,
                              self.plans / f"episode_{self._seed:04d}_step_{step:02d}_{agent.name}.png")
            told += f"; drawn in {drawn}"
        self.say(told)
        if self._log is not None:
            self._log.write({"type": "plan", "episode_seed": self._seed, "step": step, "agent": action.agent,
                             "grasp_base": None if grasp is None else grasp.tolist(),
                             "pull_base": [p.tolist() for p in pull], "png": str(drawn) if drawn else None})
        if self.plan_only:
            return PLAN_ONLY
        if self.confirm == "step" and not self.yes_no(f"Execute step {step} on {agent.name}?",
                                                      f"the confirmation of step {step}", "nothing moved"):
            self.say(f"step {step} declined: nothing moved; the episode ends here")
            return OPERATOR_DECLINED
        return None

    def status(self, index: int, name: str) -> Status:
        """The status line of agent `index`'s step: its phase, and the pull's progress."""
        def show(phase: str, fraction: float | None = None) -> None:
            self._phase[index] = phase
            self.display.show(f"step {self._step}, {name}: {phase}", fraction)
        return show

    def step_done(self) -> None:
        self.display.clear()

    def between_episodes(self, finished: int, total: int) -> None:
        """"Reset the scene, then press Enter", before the next episode; the end of input ends the run."""
        if not self.reset_pause:
            return
        with self._asking():
            answer = self.ask(f"episode {finished} of {total} done: reset the scene (box and ropes), then press Enter ")
        if answer is None:
            raise NoAnswer(f"end of input (stdin is closed) at the pause before episode {finished + 1}: the run ends "
                           f"after {finished} episode(s), everything logged so far is kept")


def _never_in_plan_only(motion: str) -> None:
    raise PoseRefused(f"refused in a plan-only run: {motion}")


def _xyz(p) -> str:
    return "(" + ", ".join(f"{float(v):+.3f}" for v in p) + ")"


def _degrees(q) -> str:
    return ", ".join(f"{float(np.degrees(v)):.1f}" for v in q)
