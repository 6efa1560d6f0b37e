"""What happens between the wizard's captures: a person places things, or the simulator does.

The wizard's steps are the same for the lab and the fake world; only the stage (and the device
factory) differ.
"""

from __future__ import annotations

import abc
from typing import Callable

import numpy as np

from app.core.errors import UserError
from app.core.ur5e import tool_down_pose

ITEM_WORDS = {"rope": "the rope", "box": "the box", "indicator": "the position indicator on the box",
              "floor_board": "the large ChArUco poster, flat on the floor",
              "glove": "a hand in the participant's glove, held still about 20 cm above the floor near the box"}


class Stage(abc.ABC):
    @abc.abstractmethod
    def arrange(self, visible: frozenset[str], why: str) -> None:
        """Exactly these of rope, box, indicator, floor_board, glove lie in the cameras' view; the rest are away."""

    @abc.abstractmethod
    def present_gripper_board(self, agent: int, arm) -> np.ndarray:
        """The small board is fixed to the gripper and faces the camera; returns the TCP pose to start from."""

    @abc.abstractmethod
    def clear_view(self, agent: int, arm, retreat_xyz) -> None:
        """The arm is out of the camera's view (for floor captures)."""


class PersonStage(Stage):
    """The lab: the wizard says what to do and waits for the person to confirm."""

    def __init__(self, say: Callable[[str], None], confirm: Callable[[str], bool]):
        self.say = say
        self.confirm = confirm

    def _wait(self, text: str) -> None:
        if not self.confirm(text):
            raise UserError("calibration stopped: a setup step was not confirmed")

    def arrange(self, visible: frozenset[str], why: str) -> None:
        present = [ITEM_WORDS[i] for i in ITEM_WORDS if i in visible]
        absent = [ITEM_WORDS[i] for i in ITEM_WORDS if i not in visible]
        text = f"{why}: in view {', '.join(present) or 'nothing but the empty floor'}"
        if absent:
            text += f"; out of view {', '.join(absent)}"
        self._wait(text + ". Ready?")

    def present_gripper_board(self, agent: int, arm) -> np.ndarray:
        self._wait(f"agent{agent}: fix the small ChArUco board to the gripper and jog the arm (tool roughly "
                   "down, 0.3-0.45 m above the floor) so that the camera sees all of the board. Ready?")
        return arm.tcp_pose()

    def clear_view(self, agent: int, arm, retreat_xyz) -> None:
        T = tool_down_pose(retreat_xyz)
        self._wait(f"agent{agent}: the arm moves to its retreat pose {tuple(retreat_xyz)} out of the camera's view. Move?")
        arm.move_linear(T, 0.1)
