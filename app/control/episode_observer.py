"""What the episode loop tells an onlooker as it goes: an interface with nothing to do by default.

run_episode calls these in order: episode_begins, then per step observed (what the cameras saw),
decided (the policy's choice, before any motion), human_event (the human partner's actions, the
robots' waits for their turn and the motions stopped for the human, as the event log gets them),
stepped (what the step did), and episode_ends. The runner's step lines and decision PNGs and the live
view (app/control/live_view.py) are observers; Observers tells several at once.
"""

from __future__ import annotations

from app.core.episode_result import EpisodeResult, StepRecord
from app.policy.base import IGPAction, Observation, Policy
from app.rig.rig import Rig


class EpisodeObserver:
    def episode_begins(self, seed: int, rig: Rig) -> None:
        """Before the episode's first observation."""

    def observed(self, obs: Observation, step: int, clock_s: float) -> None:
        """The observation the next decision is made from; `step`: the steps done so far."""

    def decided(self, obs: Observation, action: IGPAction | None, policy: Policy, step: int) -> None:
        """The policy's decision for step `step` (None: no action), before the arm moves."""

    def human_event(self, event: dict) -> None:
        """A turn-taking event (app/control/turn_taking.py): "human" (start, end, reasons), "turn_wait"
        (start, end, waited_s) or "human_stop" (agent, detected, at_rest), times on the rig's clock."""

    def stepped(self, record: StepRecord) -> None:
        """After the step, with where the box went."""

    def episode_ends(self, result: EpisodeResult) -> None:
        """After the episode's last step."""


class Observers(EpisodeObserver):
    """Several observers told in turn, in the order given."""

    def __init__(self, *observers: EpisodeObserver):
        self.observers = observers

    def episode_begins(self, seed: int, rig: Rig) -> None:
        for o in self.observers:
            o.episode_begins(seed, rig)

    def observed(self, obs: Observation, step: int, clock_s: float) -> None:
        for o in self.observers:
            o.observed(obs, step, clock_s)

    def decided(self, obs: Observation, action: IGPAction | None, policy: Policy, step: int) -> None:
        for o in self.observers:
            o.decided(obs, action, policy, step)

    def human_event(self, event: dict) -> None:
        for o in self.observers:
            o.human_event(event)

    def stepped(self, record: StepRecord) -> None:
        for o in self.observers:
            o.stepped(record)

    def episode_ends(self, result: EpisodeResult) -> None:
        for o in self.observers:
            o.episode_ends(result)
