"""The fake world's physical parameters: friction, box mass, the rope's diameter, weight and bending
stiffness. Their nominal values and the ranges that a scenario draws them from live here and only here.

Sources of the figures:
- Rope weight: Engineering ToolBox, "Polypropylene Fiber Ropes - Strengths" (weight column): 8 mm
  0.03 kg/m, 16 mm 0.11 kg/m, i.e. a bulk density of about 550-600 kg/m^3 over the rope's circle.
  Nylon (specific gravity 1.14) and cotton (1.54) ropes of the same lay weigh about 1.25x and 1.7x a
  polypropylene/polyethylene one (0.91-0.95), which gives the 550-1000 kg/m^3 range below.
- Bending stiffness: Peirce's cantilever test (F. T. Peirce, "The handle of cloth as a measurable
  quantity", J. Textile Inst. 21, 1930): a strip with bending length c and weight w per metre has a
  flexural rigidity EI = w c^3. Soft laid cotton/nylon/PE ropes of 8-16 mm have bending lengths of a
  few cm to about 20 cm (our estimate; a lab measures its rope's c with a ruler over a table edge).
- Friction: dry sliding friction of textile or cardboard is about 0.5-0.7 on concrete, 0.3-0.4 on
  smooth vinyl and 0.6-0.9 on carpet (general dry-friction tables; our estimates for these pairs,
  to be checked on the lab's floor with a tilt-board test: mu = tan of the angle where it slides).
- Box mass: the paper gives none; ours spans light to filled boxes of its sizes around the 0.6 kg the
  world used so far.

NOMINAL keeps the world as it was before these were drawn (0.5 friction, a 0.6 kg box, a 16 mm rope
of 500 kg/m^3), with a soft rope (bending length 10 cm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

G = 9.81

ROPE_FLOOR_FRICTION_RANGE = (0.3, 0.9)  # vinyl .. carpet
BOX_FLOOR_FRICTION_RANGE = (0.3, 0.7)  # cardboard on vinyl .. carpet
BOX_MASS_RANGE_KG = (0.4, 1.0)
ROPE_DIAMETER_RANGE_M = (0.008, 0.016)
ROPE_BULK_DENSITY_RANGE = (550.0, 1000.0)  # kg/m^3 over the rope's circle: PE/PP .. cotton
ROPE_BENDING_LENGTH_RANGE_M = (0.05, 0.20)  # Peirce's c


def flexural_rigidity(mass_per_m: float, bending_length_m: float) -> float:
    """EI (N m^2) of a rope with this weight and Peirce bending length: EI = w c^3."""
    return mass_per_m * G * bending_length_m**3


def rope_mass_per_m(diameter_m: float, bulk_density: float) -> float:
    return bulk_density * np.pi * diameter_m**2 / 4


@dataclass(frozen=True)
class Physics:
    """One scenario's physical parameters.

    rope_bend_stiffness is the rope's flexural rigidity EI in N m^2 (bending moment per unit
    curvature); the world turns it into a hinge stiffness of EI / link length (N m/rad) per link.
    The rope's rest shape is the shape it is laid in.
    """

    rope_floor_friction: float
    box_floor_friction: float
    box_mass_kg: float
    rope_diameter_m: float
    rope_mass_per_m: float  # kg/m
    rope_bend_stiffness: float  # EI, N m^2

    @property
    def rope_radius_m(self) -> float:
        return self.rope_diameter_m / 2


NOMINAL = Physics(
    rope_floor_friction=0.5,
    box_floor_friction=0.5,
    box_mass_kg=0.6,
    rope_diameter_m=0.016,
    rope_mass_per_m=rope_mass_per_m(0.016, 500.0),
    rope_bend_stiffness=flexural_rigidity(rope_mass_per_m(0.016, 500.0), 0.10),
)

# What draw_physics can give (the extremes of weight and stiffness follow from the ranges above).
RANGES: dict[str, tuple[float, float]] = {
    "rope_floor_friction": ROPE_FLOOR_FRICTION_RANGE,
    "box_floor_friction": BOX_FLOOR_FRICTION_RANGE,
    "box_mass_kg": BOX_MASS_RANGE_KG,
    "rope_diameter_m": ROPE_DIAMETER_RANGE_M,
    "rope_mass_per_m": (rope_mass_per_m(ROPE_DIAMETER_RANGE_M[0], ROPE_BULK_DENSITY_RANGE[0]),
                        rope_mass_per_m(ROPE_DIAMETER_RANGE_M[1], ROPE_BULK_DENSITY_RANGE[1])),
    "rope_bend_stiffness": (
        flexural_rigidity(rope_mass_per_m(ROPE_DIAMETER_RANGE_M[0], ROPE_BULK_DENSITY_RANGE[0]),
                          ROPE_BENDING_LENGTH_RANGE_M[0]),
        flexural_rigidity(rope_mass_per_m(ROPE_DIAMETER_RANGE_M[1], ROPE_BULK_DENSITY_RANGE[1]),
                          ROPE_BENDING_LENGTH_RANGE_M[1]),
    ),
}


def draw_physics(rng: np.random.Generator) -> Physics:
    """One lab's floor, box and rope: each drawn uniformly from its range."""
    diameter = float(rng.uniform(*ROPE_DIAMETER_RANGE_M))
    mass_per_m = float(rope_mass_per_m(diameter, rng.uniform(*ROPE_BULK_DENSITY_RANGE)))
    return Physics(
        rope_floor_friction=float(rng.uniform(*ROPE_FLOOR_FRICTION_RANGE)),
        box_floor_friction=float(rng.uniform(*BOX_FLOOR_FRICTION_RANGE)),
        box_mass_kg=float(rng.uniform(*BOX_MASS_RANGE_KG)),
        rope_diameter_m=diameter,
        rope_mass_per_m=mass_per_m,
        rope_bend_stiffness=float(flexural_rigidity(mass_per_m, rng.uniform(*ROPE_BENDING_LENGTH_RANGE_M))),
    )


# A stream of its own, so that drawing the physics leaves every seed's layout as it was.
PHYSICS_STREAM = 30


def physics_for_seed(seed: int) -> Physics:
    """The physics of the scenario with this seed: the same seed always gives the same values."""
    return draw_physics(np.random.default_rng([seed, PHYSICS_STREAM]))
