"""The Robotiq 2F-85 URCap socket (port 63352) as the UR controller emulator serves it.

ASCII protocol (docs/hardware.md): `SET VAR v [VAR v ...]` answers exactly `ack`; `GET VAR` answers
`VAR n`. Positions run 0 (open) .. 255 (closed). OBJ: 0 moving, 1 object found while opening,
2 object found while closing, 3 at the requested position. OBJ drops to 0 the moment a move is
commanded, so a waiting client cannot see the previous move's result.
"""

from __future__ import annotations

import threading

WRITABLE = ("ACT", "GTO", "ATR", "ADR", "FOR", "SPE", "POS")
ACTIVATION_S = 0.3


class RobotiqEmulator:
    def __init__(self):
        self._lock = threading.Lock()
        self.vars = {"ACT": 0, "GTO": 0, "ATR": 0, "ADR": 0, "FOR": 0, "SPE": 0, "POS": 0,
                     "STA": 0, "PRE": 0, "OBJ": 0, "FLT": 0}
        self.position = 0.0  # actual finger position, 0..255
        self.object_at: int | None = None  # where closing fingers meet an object (a rope), if any
        self._activating = 0.0

    def place_object(self, position: int | None) -> None:
        """Where closing fingers meet an object from now on (None: nowhere). Fingers stopped on the
        object they lose close on to the requested position, as a 2F-85 reports it: gOBJ 3, "at
        requested position, no object detected or object has been lost / dropped" (Robotiq 2F-85 &
        2F-140 instruction manual, gripper status registers)."""
        with self._lock:
            self.object_at = position
            if position is None and self.vars["OBJ"] == 2:
                self.vars["OBJ"] = 0  # moving again

    def handle(self, line: str) -> str:
        words = line.split()
        if len(words) >= 3 and words[0] == "SET" and len(words) % 2 == 1:
            with self._lock:
                for name, value in zip(words[1::2], words[2::2]):
                    if name in WRITABLE and value.lstrip("-").isdigit():
                        self._set(name, max(0, min(255, int(value))))
            return "ack"
        if len(words) == 2 and words[0] == "GET":
            with self._lock:
                if words[1] == "POS":
                    return f"POS {int(round(self.position))}\n"
                return f"{words[1]} {self.vars.get(words[1], 0)}\n"
        return "?\n"

    def _set(self, name: str, value: int) -> None:
        self.vars[name] = value
        if name == "ACT":
            if value == 0:
                self.vars.update(STA=0, GTO=0)
            elif self.vars["STA"] == 0:
                self.vars["STA"] = 1
                self._activating = ACTIVATION_S
        if name == "POS":
            self.vars["PRE"] = value
        if name in ("POS", "GTO") and self.vars["GTO"] and self.vars["STA"] == 3:
            self.vars["OBJ"] = 0  # moving

    def step(self, dt: float) -> None:
        with self._lock:
            v = self.vars
            if v["STA"] == 1:
                self._activating -= dt
                if self._activating <= 0:
                    v["STA"] = 3
                    v["OBJ"] = 3
                return
            if v["STA"] != 3 or not v["GTO"] or v["OBJ"] != 0:
                return
            # Full stroke in 2.0 s at SPE 0 down to 0.5 s at SPE 255 (2F-85: 20..150 mm/s over 85 mm).
            rate = 255.0 / (2.0 - 1.5 * v["SPE"] / 255.0)
            goal = float(v["PRE"])
            blocked = None
            if self.object_at is not None and goal > self.position and goal > self.object_at >= self.position:
                goal, blocked = float(self.object_at), 2
            step = rate * dt
            if abs(goal - self.position) <= step:
                self.position = goal
                v["OBJ"] = blocked or 3
            else:
                self.position += step if goal > self.position else -step
