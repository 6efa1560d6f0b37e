"""The reality-gap shifts: named ways the fake world, its sensors or its devices differ from the world
the policy learned in, each applied to every episode of `deri eval --fake --shift NAME=VALUE[,...]`
and, in a standard set, by `deri sweep`.

Every shift is defined here and nowhere else: its name, what it changes, the values it takes and how
it is applied. A shift acts on a `WorldSetup` (the scenario's physical parameters, the world's look,
the calibration error, the arm's pull and the gripper's misses) before the world is built; values
that change nothing (`Shift.nominal`) leave the world as it always is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from app.core.errors import UserError
from sim_fakes.appearance import Appearance, toward_tolerance_edge
from sim_fakes.physics import Physics

# The shift as the rig request carries it: (name, value) pairs in the order of SHIFTS.
ShiftValues = tuple[tuple[str, float], ...]


@dataclass(frozen=True)
class WorldSetup:
    """What the shifts change, before the world is built."""

    physics: Physics
    appearance: Appearance
    camera_offset_m: float = 0.0  # how far the calibration the policy uses puts each camera from its true place
    camera_tilt_rad: float = 0.0  # and how far it turns it
    pull_short_m: float = 0.0  # each motion holding the rope stops this far before its goal
    grasp_miss_rate: float = 0.0  # probability that a grasp enclosing the rope holds nothing


@dataclass(frozen=True)
class Shift:
    name: str
    changes: str  # what VALUE does, in words (the table of docs/results.md)
    unit: str  # "x" for a factor
    valid: tuple[float, float]  # the values it takes, both ends included
    nominal: float  # the value that changes nothing
    apply: Callable[[WorldSetup, float], WorldSetup]

    def valid_text(self) -> str:
        return f"{self.name} ({self.range_text()})"

    def range_text(self) -> str:
        lo, hi = self.valid
        if self.unit == "x":
            return f"x{lo:g} to x{hi:g}"
        return f"{lo:g} to {hi:g}" + (f" {self.unit}" if self.unit else "")


def _scaled_physics(field: str) -> Callable[[WorldSetup, float], WorldSetup]:
    def apply(setup: WorldSetup, factor: float) -> WorldSetup:
        physics = replace(setup.physics, **{field: getattr(setup.physics, field) * factor})
        return replace(setup, physics=physics)
    return apply


SHIFTS: dict[str, Shift] = {s.name: s for s in (
    Shift("rope-floor-friction", "the friction between the ropes and the floor, times VALUE", "x", (0.1, 10.0),
          1.0, _scaled_physics("rope_floor_friction")),
    Shift("box-floor-friction", "the friction between the box and the floor, times VALUE", "x", (0.1, 10.0),
          1.0, _scaled_physics("box_floor_friction")),
    Shift("box-mass", "the box's mass, times VALUE", "x", (0.1, 10.0), 1.0, _scaled_physics("box_mass_kg")),
    Shift("rope-stiffness", "the ropes' bending stiffness, times VALUE", "x", (0.1, 10.0), 1.0,
          _scaled_physics("rope_bend_stiffness")),
    Shift("camera-offset-mm", "the calibration the policy uses puts each camera VALUE mm from its true position "
          "(a direction drawn per agent and episode); the camera renders from its true pose", "mm", (0.0, 100.0),
          0.0, lambda s, v: replace(s, camera_offset_m=v / 1000.0)),
    Shift("camera-tilt-deg", "the calibration the policy uses turns each camera VALUE degrees about an axis "
          "drawn per agent and episode; the camera renders from its true pose", "deg", (0.0, 10.0), 0.0,
          lambda s, v: replace(s, camera_tilt_rad=math.radians(v))),
    Shift("depth-noise", "the depth camera's stereo noise (sigma = z^2 s / (f b)), times VALUE", "x", (0.0, 10.0),
          1.0, lambda s, v: replace(s, appearance=replace(s.appearance,
                                                          depth_noise_scale=s.appearance.depth_noise_scale * v))),
    Shift("lighting", "the light moves the rope's, box's and indicator's colours VALUE of the way to the edge of "
          "their calibrated tolerance (sim_fakes/appearance.py: hue +6 degrees, saturation x0.85, value x0.80 at "
          "1; beyond 1, past it)", "", (0.0, 2.0), 0.0,
          lambda s, v: replace(s, appearance=toward_tolerance_edge(s.appearance, v))),
    Shift("pull-short-mm", "every motion the arm makes holding the rope ends VALUE mm before its goal, on its "
          "line (the arm reports where it stopped)", "mm", (0.0, 100.0), 0.0,
          lambda s, v: replace(s, pull_short_m=v / 1000.0)),
    Shift("grasp-miss", "a grasp whose fingers enclose the rope holds nothing with probability VALUE", "",
          (0.0, 1.0), 0.0, lambda s, v: replace(s, grasp_miss_rate=v)),
)}

# deri sweep's standard set (issue 30), each entry one cell: rope-floor and box-floor friction x0.5 and
# x2, box mass x0.5 and x2, rope stiffness x0.3 and x3, camera extrinsics off by 5 mm / 0.5 degrees and
# by 10 mm / 1 degree, depth noise x2, the colours at the edge of their tolerance, pulls 1 cm short,
# one grasp in ten missed.
STANDARD_SET: tuple[ShiftValues, ...] = (
    (("rope-floor-friction", 0.5),), (("rope-floor-friction", 2.0),),
    (("box-floor-friction", 0.5),), (("box-floor-friction", 2.0),),
    (("box-mass", 0.5),), (("box-mass", 2.0),),
    (("rope-stiffness", 0.3),), (("rope-stiffness", 3.0),),
    (("camera-offset-mm", 5.0), ("camera-tilt-deg", 0.5)), (("camera-offset-mm", 10.0), ("camera-tilt-deg", 1.0)),
    (("depth-noise", 2.0),),
    (("lighting", 1.0),),
    (("pull-short-mm", 10.0),),
    (("grasp-miss", 0.1),),
)
NOMINAL = "nominal"


def valid_shifts() -> str:
    return ", ".join(s.valid_text() for s in SHIFTS.values())


def parse(text: str) -> ShiftValues:
    """NAME=VALUE[,NAME=VALUE] as the --shift flag takes it; an unknown name, a value outside its range
    or a name given twice is a UserError that lists the valid shifts."""
    values: dict[str, float] = {}
    for part in (p.strip() for p in text.split(",")):
        name, sep, raw = part.partition("=")
        name = name.strip()
        if not sep:
            raise UserError(f"--shift {part!r}: expected NAME=VALUE; valid shifts: {valid_shifts()}")
        if name not in SHIFTS:
            raise UserError(f"--shift: unknown shift {name!r}; valid shifts: {valid_shifts()}")
        if name in values:
            raise UserError(f"--shift: {name} is given twice")
        try:
            value = float(raw)
        except ValueError:
            raise UserError(f"--shift {name}={raw.strip()}: the value must be a number; valid shifts: "
                            f"{valid_shifts()}") from None
        lo, hi = SHIFTS[name].valid
        if not (math.isfinite(value) and lo <= value <= hi):
            raise UserError(f"--shift {name}={raw.strip()} is outside {SHIFTS[name].range_text()}; valid shifts: "
                            f"{valid_shifts()}")
        values[name] = value
    return tuple((name, values[name]) for name in SHIFTS if name in values)


def label(shift: ShiftValues) -> str:
    """The shift as --shift writes it (`nominal` for none): a cell's name in the sweep."""
    return ",".join(f"{name}={value:g}" for name, value in shift) or NOMINAL


def standard_set(only: frozenset[str] | None = None) -> tuple[ShiftValues, ...]:
    """The standard set's cells; `only`: the cells that use any of these shifts."""
    if only is not None:
        unknown = sorted(only - set(SHIFTS))
        if unknown:
            raise UserError(f"--shifts: unknown shift {unknown[0]!r}; valid shifts: {', '.join(SHIFTS)}")
        return tuple(cell for cell in STANDARD_SET if any(name in only for name, _ in cell))
    return STANDARD_SET


def apply(setup: WorldSetup, shift: ShiftValues) -> WorldSetup:
    for name, value in shift:
        setup = SHIFTS[name].apply(setup, value)
    return setup


def believed_camera_pose(T_base_cam: np.ndarray, setup: WorldSetup, rng: np.random.Generator) -> np.ndarray:
    """The camera pose the policy is given: the true one moved by the setup's offset in a random
    direction and turned by its tilt about a random axis through the camera (both in the base frame)."""
    if setup.camera_offset_m == 0.0 and setup.camera_tilt_rad == 0.0:
        return T_base_cam.copy()
    direction, axis = (v / np.linalg.norm(v) for v in rng.standard_normal((2, 3)))
    believed = T_base_cam.copy()
    believed[:3, :3] = _axis_angle(axis, setup.camera_tilt_rad) @ T_base_cam[:3, :3]
    believed[:3, 3] += setup.camera_offset_m * direction
    return believed


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def table_rows() -> list[tuple[str, str, str, str]]:
    """(name, what it changes, valid values, standard values) for the results document."""
    rows = []
    for s in SHIFTS.values():
        standard = sorted({v for cell in STANDARD_SET for n, v in cell if n == s.name})
        rows.append((s.name, s.changes, f"{s.range_text()}; nominal {s.nominal:g}",
                     ", ".join(f"{v:g}" for v in standard)))
    return rows
