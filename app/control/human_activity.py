"""Is the human partner acting? From the cameras and from an explicit signal (a key press).

Camera cues, per monitoring camera: a gloved hand in view, or, while the robot is still, the rope,
box or indicator masks changing between polls (the robot's own motion moves them too, so that cue is
ignored while it moves). Any cue, or a pending key press, counts as activity.

Key presses are read by a thread that waits on the terminal (or any readable file: a pipe, a pty)
with select, so nothing in the episode loop blocks on it; a press is latched until the loop takes
it. On a terminal the thread reads single keys (cbreak mode) and gives the terminal back, in its
normal line mode, while an operator's question is asked (`KeySignal.pausing`, or `keys_paused()`
around any code that reads the terminal itself).
"""

from __future__ import annotations

import os
import select
import sys
import termios
import threading
import tty
import weakref
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass

import cv2
import numpy as np

from app.hardware.interfaces import RGBDCamera
from app.perception.segmentation import OTHER, ColourThresholds, hand_mask, segment

MONITOR_WIDTH = 212  # masks compared at this width: enough to see a hand, cheap at any camera size


@dataclass(frozen=True)
class ActivityReading:
    active: bool
    reasons: tuple[str, ...]


_WATCHING: weakref.WeakSet[KeySignal] = weakref.WeakSet()  # the key signals started and not stopped


@contextmanager
def keys_paused() -> Iterator[None]:
    """Every key signal paused while the caller reads the terminal itself (an operator's question)."""
    with ExitStack() as stack:
        for signal in list(_WATCHING):
            stack.enter_context(signal.paused())
        yield


class _PausingStdin:
    """sys.stdin while a key signal watches it: a line read by anyone (an operator's question, input())
    is read with the signal paused and the terminal in its own line mode."""

    def __init__(self, stdin, signal: KeySignal):
        self._stdin, self._signal = stdin, signal

    def readline(self, *args):
        with self._signal.paused():
            return self._stdin.readline(*args)

    def read(self, *args):
        with self._signal.paused():
            return self._stdin.read(*args)

    def __iter__(self):
        return iter(self.readline, "")

    def __getattr__(self, name):
        return getattr(self._stdin, name)


class KeySignal:
    """Any key pressed in the terminal (or bytes written to `stream`) signals human activity. Watching
    the process's stdin, it puts a stand-in there for as long as it watches, so that code reading a
    line from sys.stdin pauses it meanwhile."""

    def __init__(self, stream=None):
        self.stream = stream if stream is not None else sys.stdin
        self._pending = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()  # held while the thread reads: a pause waits for it to finish
        self._paused = False
        self._fd: int | None = None
        self._saved = None  # the terminal's own mode, while it is in cbreak mode
        self._thread: threading.Thread | None = None
        self._own_stdin = None  # sys.stdin as it was, while a stand-in is there
        self.presses = 0
        self.ended = False  # the end of input came (stdin closed): no press can come any more

    def start(self) -> KeySignal:
        if self._thread is None:
            try:
                self._fd = self.stream.fileno()
            except (AttributeError, OSError, ValueError):
                self.ended = True
                return self  # nothing to read (stdin replaced by an object without a file): no presses
            if self.stream is sys.stdin:
                self._own_stdin = sys.stdin
                sys.stdin = _PausingStdin(sys.stdin, self)
            with self._lock:
                self._single_keys()  # from now on a key counts, before the thread's first look
            self._thread = threading.Thread(target=self._watch, name="key-signal", daemon=True)
            self._thread.start()
            _WATCHING.add(self)
        return self

    def _single_keys(self) -> None:
        if self._saved is None and os.isatty(self._fd):  # a single key, without Enter
            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)

    def _line_mode(self) -> None:
        if self._saved is not None:
            try:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass  # the terminal is gone: nothing to give back
            self._saved = None

    def _watch(self) -> None:
        try:
            while not self._stop.is_set():
                with self._lock:
                    if not self._paused:
                        self._single_keys()
                        ready, _, _ = select.select([self._fd], [], [], 0.05)
                        if ready:
                            if not os.read(self._fd, 1024):
                                self.ended = True
                                return  # end of input: no more presses can come
                            self.presses += 1
                            self._pending.set()
                if self._paused:
                    self._stop.wait(0.05)
        except OSError:
            return  # the terminal went away
        finally:
            with self._lock:
                self._line_mode()

    @contextmanager
    def paused(self) -> Iterator[None]:
        """The terminal back in line mode, unread by this signal, while someone else reads it."""
        with self._lock:
            self._paused = True
            self._line_mode()
        try:
            yield
        finally:
            with self._lock:  # single keys again before anything more is typed
                self._paused = False
                if self._thread is not None and self._thread.is_alive():
                    self._single_keys()

    def pausing(self, ask: Callable[[str], bool]) -> Callable[[str], bool]:
        """`ask` (an operator's yes/no question on the terminal) with this signal paused meanwhile."""
        def asked(question: str) -> bool:
            with self.paused():
                return ask(question)
        return asked

    def press(self) -> None:
        """Signal activity from code (tests)."""
        self._pending.set()

    def take(self) -> bool:
        """Whether a key was pressed since the last call."""
        pressed = self._pending.is_set()
        self._pending.clear()
        return pressed

    def stop(self) -> None:
        _WATCHING.discard(self)
        if self._own_stdin is not None and isinstance(sys.stdin, _PausingStdin) and sys.stdin._signal is self:
            sys.stdin = self._own_stdin
        self._own_stdin = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


class ActivityDetector:
    """`thresholds`: one ColourThresholds for every camera, or one per camera (each camera's calibrated
    glove and scene colours)."""

    def __init__(self, cameras: list[RGBDCamera], thresholds: ColourThresholds | Sequence[ColourThresholds],
                 signal: KeySignal | None = None, hand_pixels: int = 12, motion_pixels: int = 25):
        self.cameras = cameras
        self.thresholds = [thresholds] * len(cameras) if isinstance(thresholds, ColourThresholds) else list(thresholds)
        if len(self.thresholds) != len(cameras):
            raise ValueError(f"{len(self.thresholds)} colour thresholds for {len(cameras)} monitoring cameras")
        self.signal = signal
        self.hand_pixels = hand_pixels
        self.motion_pixels = motion_pixels
        self._previous: list[np.ndarray | None] = [None] * len(cameras)

    def reset_motion_baseline(self) -> None:
        """Forget the last masks (after the robot moved, its own effect is not the human's)."""
        self._previous = [None] * len(self.cameras)

    def poll(self, robot_moving: bool, look: bool = True) -> ActivityReading:
        """`look` False: only the key signal (cheap), not the cameras."""
        reasons = []
        if self.signal is not None and self.signal.take():
            reasons.append("key")
        for i, camera in enumerate(self.cameras if look else ()):
            thresholds = self.thresholds[i]
            frame = camera.read()
            if frame.rgb.shape[1] > MONITOR_WIDTH:
                scale = MONITOR_WIDTH / frame.rgb.shape[1]
                frame = type(frame)(cv2.resize(frame.rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA),
                                    frame.depth_m, frame.intrinsics, frame.timestamp)
            if int(hand_mask(frame, thresholds).sum()) >= self.hand_pixels:
                reasons.append(f"hand in camera {i}")
            if robot_moving:
                self._previous[i] = None
                continue
            labels = segment(frame, thresholds)
            previous = self._previous[i]
            if previous is not None:
                changed = (labels != previous) & ((labels != OTHER) | (previous != OTHER))
                if int(changed.sum()) >= self.motion_pixels:
                    reasons.append(f"scene moved in camera {i}")
            self._previous[i] = labels
        return ActivityReading(bool(reasons), tuple(reasons))
