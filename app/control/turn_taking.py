"""Human-priority turn-taking (paper, Section V-C): the robot acts only when the human partner has
been idle for `timeout` seconds, never starts a motion while the human is active, and stops a motion
the human interrupts. Time is the rig's clock, so in fake mode waits cost no wall time.

Every human action (from the first poll that saw it to the first that did not), every wait for the
robots' turn and every motion stopped (or not started) for the human goes to the episode's log.

Default timeout, 5 s: long enough for a partner to let go of a rope, look, and reach for it again
without the robot cutting in; short enough that a partner who is done is not left waiting. The paper
does not give its value.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from app.control.human_activity import ActivityDetector, KeySignal
from app.core.errors import UserError
from app.hardware.interfaces import Arm, Clock, MotionAborted
from app.perception.segmentation import ColourThresholds
from app.rig.rig import Rig, RigRequest, reads_keys, watches_cameras

DEFAULT_TIMEOUT_S = 5.0
POLL_PERIOD_S = 0.5  # between looks while waiting: a hand is in view about 1 s before it reaches the rope
# Between camera looks while an arm moves: the arm adapters poll the watch far more often (the UR5e
# every 4 ms), and a D455 delivers a new frame only every 33 ms; key presses are read at every poll.
WATCH_PERIOD_S = 0.1

@dataclass
class TurnRecord:
    waited_s: float
    activity: list[tuple[float, float, tuple[str, ...]]] = field(default_factory=list)  # (start, end, why)


class HumanKeptActing(Exception):
    """The human did not leave the robot a turn within the longest wait."""


class KeysEnded(UserError):
    """Key presses were the only cue, and the terminal's input ended."""


class TurnTaking:
    def __init__(self, clock: Clock, detector: ActivityDetector, timeout: float = DEFAULT_TIMEOUT_S,
                 poll_period: float = POLL_PERIOD_S, max_wait: float = 300.0, watch_period: float = WATCH_PERIOD_S):
        self.clock = clock
        self.detector = detector
        self.timeout = timeout
        self.poll_period = poll_period
        self.max_wait = max_wait
        self.watch_period = watch_period
        self.log: Callable[[dict], None] = lambda event: None  # the episode's event log (attach)
        self._current: list | None = None  # [start, last seen, reasons] of the human action in progress
        self._last_look: float | None = None
        self._detected: tuple[float, tuple[str, ...]] | None = None
        self._said_keys_ended = False

    def attach(self, log: Callable[[dict], None]) -> None:
        """Where this episode's human actions, waits and stops are written."""
        self.log = log

    def _seen(self, now: float, reasons: tuple[str, ...]) -> None:
        if self._current is None:
            self._current = [now, now, list(reasons)]
        else:
            self._current[1] = now
            self._current[2].extend(r for r in reasons if r not in self._current[2])

    def _ended(self, now: float, record: TurnRecord | None, ongoing: bool = False) -> None:
        if self._current is None:
            return
        start, _, reasons = self._current
        self._current = None
        event = {"type": "human", "start": start, "end": now, "reasons": reasons}
        self.log({**event, "ongoing": True} if ongoing else event)
        if record is not None:
            record.activity.append((start, now, tuple(reasons)))

    def wait_for_turn(self) -> TurnRecord:
        """Block until the human has been idle for `timeout`, counted from the first poll that saw
        no activity, so the wait never starts before the human's action has really ended."""
        start = self.clock.now()
        record = TurnRecord(0.0)
        self.detector.reset_motion_baseline()
        idle_since = None
        while True:
            reading = self.detector.poll(robot_moving=False)
            now = self.clock.now()
            self._check_keys(now)
            if reading.active:
                idle_since = None
                self._seen(now, reading.reasons)
            else:
                self._ended(now, record)
                if idle_since is None:
                    idle_since = now
                if now - idle_since >= self.timeout:
                    record.waited_s = now - start
                    self.log({"type": "turn_wait", "start": start, "end": now, "waited_s": record.waited_s,
                              "human_actions": len(record.activity)})
                    return record
            if now - start > self.max_wait:
                self.log({"type": "turn_wait", "start": start, "end": now, "waited_s": now - start,
                          "human_actions": len(record.activity), "gave_up": True})
                raise HumanKeptActing(f"the human partner kept acting for {self.max_wait:.0f} s")
            self.clock.sleep(self.poll_period)

    def _check_keys(self, now: float) -> None:
        """The end of input on the key signal is logged once; with no camera watching as well, nothing
        could tell the robots any more that the partner acts, and the run ends."""
        signal = self.detector.signal
        if signal is None or not signal.ended:
            return
        if not self._said_keys_ended:
            self._said_keys_ended = True
            self.log({"type": "keys_ended", "time": now})
        if not self.detector.cameras:
            raise KeysEnded("end of input (stdin is closed): --human keys can no longer hear the partner; "
                            "the run ends here, the arms stopped")

    def human_active(self) -> bool:
        """The watch condition during robot motion (mask motion is the robot's own then): the key
        signal at every call, the cameras at most every `watch_period`."""
        now = self.clock.now()
        self._check_keys(now)
        look = self._last_look is None or now - self._last_look >= self.watch_period
        reading = self.detector.poll(robot_moving=True, look=look)
        if look:
            self._last_look = now
        if reading.active:
            self._seen(now, reading.reasons)
            self._detected = (now, reading.reasons)
        return reading.active

    @contextmanager
    def watch(self, arm: Arm, agent: int) -> Iterator[None]:
        """The arm's motions inside stop (or do not start) while the human acts; each such stop is logged
        with when the human was seen and when the arm was at rest."""
        self._last_look = None  # the first motion starts on a fresh look
        self._detected = None
        try:
            with arm.watching(self.human_active):
                yield
        except MotionAborted:
            at_rest = self.clock.now()
            detected, reasons = self._detected or (at_rest, ())
            self.log({"type": "human_stop", "agent": agent, "detected": detected, "at_rest": at_rest,
                      "reasons": list(reasons)})
            raise

    def finish(self) -> None:
        """The episode ends: a human action still in progress is logged (ongoing), ending when it was last seen."""
        if self._current is not None:
            self._ended(self._current[1], None, ongoing=True)


def turn_taking_for(rig: Rig, request: RigRequest, human_timeout: float) -> TurnTaking | None:
    """Turn-taking when a human partner takes part: watched through the rig's monitoring cameras
    (its main cameras if it has none) with their glove colours, and, with keys, any key pressed in
    the terminal (the operator's questions pause it)."""
    if request.human is None:
        return None
    cameras, thresholds = [], []
    if watches_cameras(request.human):
        cameras = rig.monitors or [agent.camera for agent in rig.agents]
        thresholds = rig.monitor_thresholds or [ColourThresholds()] * len(cameras)
        if not cameras:
            raise UserError(f"--human {request.human}: no camera watches for the human partner")
    signal = None
    if reads_keys(request.human):
        signal = KeySignal().start()
        rig.on_close.append(signal.stop)
        rig.confirm = signal.pausing(rig.confirm)
    return TurnTaking(rig.clock, ActivityDetector(cameras, thresholds, signal), timeout=human_timeout)
