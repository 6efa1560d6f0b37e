"""How the fake world looks, drawn per seed, so perception is tested under varied looks rather than
tuned to one: light intensity and direction, shadows, floor texture and colours, the rope, box and
indicator colours within a tolerance of the calibrated ones, and the camera's noise.

PLAIN is the look the world always had (one light, a grey checker floor, the calibrated colours).
Floors stay low-saturation (grey, beige, wood-like, blue-grey: what lab floors are); a floor as
saturated as the rope would defeat any colour segmentation, and depth cannot tell a 16 mm rope from
the floor it lies on at 4 m (the stereo noise there is larger than the rope).
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, replace

import numpy as np

Colour = tuple[float, float, float, float]

ROPE_RGBA: Colour = (0.90, 0.35, 0.05, 1)  # orange
BOX_RGBA: Colour = (0.15, 0.55, 0.20, 1)  # green
INDICATOR_RGBA: Colour = (0.75, 0.10, 0.80, 1)  # magenta

# Tolerances of the drawn colours around the calibrated ones, in HSV: what a re-dyed rope, another
# print of the box or a different camera's white balance moves them by.
HUE_TOLERANCE_DEG = 6.0
SATURATION_SCALE = (0.85, 1.05)
VALUE_SCALE = (0.80, 1.15)

FLOOR_TEXTURES = ("checker", "gradient", "flat")
FLOOR_MARKS = ("none", "random", "edge")


@dataclass(frozen=True)
class Appearance:
    light_diffuse: float = 0.8  # the directional light's intensity (grey level 0-1)
    light_direction: tuple[float, float, float] = (0.2, 0.1, -1.0)
    light_tint: tuple[float, float, float] = (1.0, 1.0, 1.0)  # slight warm/cool cast of the light
    headlight_ambient: float = 0.1  # MuJoCo's defaults
    headlight_diffuse: float = 0.4
    shadows: bool = False
    floor_texture: str = "checker"
    floor_mark: str = "none"  # MuJoCo builtin marks: "random" speckles noise-like dots over the texture
    floor_mark_fraction: float = 0.0
    floor_rgb1: tuple[float, float, float] = (0.42, 0.42, 0.40)
    floor_rgb2: tuple[float, float, float] = (0.47, 0.46, 0.44)
    floor_mark_rgb: tuple[float, float, float] = (0.3, 0.3, 0.3)
    floor_repeat: float = 20.0  # texture repeats over the 24 m floor
    rope_rgba: Colour = ROPE_RGBA
    box_rgba: Colour = BOX_RGBA
    indicator_rgba: Colour = INDICATOR_RGBA
    colour_noise: int = 5  # camera colour noise: uniform integers in [-n, n] per channel
    depth_noise_scale: float = 1.0  # times the D455 stereo error model
    hole_fraction: float = 0.005  # depth pixels missing at random
    hole_patches: int = 0  # blobs of missing depth (shiny or dark spots a stereo matcher fails on)

    def quality_xml(self) -> str:
        return f'<quality shadowsize="{2048 if self.shadows else 0}"/>'

    def headlight_xml(self) -> str:
        a, d = self.headlight_ambient, self.headlight_diffuse
        return f'<headlight ambient="{a} {a} {a}" diffuse="{d} {d} {d}"/>'

    def floor_asset_xml(self) -> str:
        mark = ""
        if self.floor_mark != "none":
            mark = f' mark="{self.floor_mark}" markrgb="{_join(self.floor_mark_rgb)}"'
            if self.floor_mark == "random":
                mark += f' random="{self.floor_mark_fraction}"'
        return (f'<texture name="floor" type="2d" builtin="{self.floor_texture}" rgb1="{_join(self.floor_rgb1)}" '
                f'rgb2="{_join(self.floor_rgb2)}" width="256" height="256"{mark}/>'
                f'<material name="floor" texture="floor" texrepeat="{self.floor_repeat} {self.floor_repeat}"/>')

    def light_xml(self) -> str:
        diffuse = _join(np.multiply(self.light_tint, self.light_diffuse))
        return (f'<light directional="true" pos="0 0 6" dir="{_join(self.light_direction)}" diffuse="{diffuse}" '
                f'castshadow="{str(self.shadows).lower()}"/>')


PLAIN = Appearance()


def draw_appearance(seed: int) -> Appearance:
    """A random look; the same seed always gives the same look."""
    rng = np.random.default_rng([seed, 0xA77E])  # its own stream: scenario draws stay as they were
    elevation = np.radians(rng.uniform(30.0, 85.0))
    azimuth = rng.uniform(-np.pi, np.pi)
    direction = (np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), -np.sin(elevation))
    texture = str(rng.choice(FLOOR_TEXTURES))
    mark = str(rng.choice(FLOOR_MARKS, p=[0.4, 0.4, 0.2]))
    rgb1 = _floor_colour(rng)
    # Second colour: a lighter or darker shade of the first, sometimes a clearly different tone.
    shade = rng.uniform(0.6, 1.4)
    rgb2 = _floor_colour(rng) if rng.random() < 0.3 else tuple(float(min(1.0, c * shade)) for c in rgb1)
    return Appearance(
        light_diffuse=float(rng.uniform(0.25, 1.0)),
        light_direction=tuple(float(v) for v in direction),
        light_tint=tuple(float(v) for v in 1.0 + rng.uniform(-0.05, 0.05, 3)),
        headlight_ambient=float(rng.uniform(0.05, 0.3)),
        headlight_diffuse=float(rng.uniform(0.1, 0.5)),
        shadows=bool(rng.random() < 0.5),
        floor_texture=texture,
        floor_mark=mark,
        floor_mark_fraction=float(rng.uniform(0.02, 0.2)),
        floor_rgb1=rgb1,
        floor_rgb2=rgb2,
        floor_mark_rgb=_floor_colour(rng),
        floor_repeat=float(rng.choice([4.0, 10.0, 20.0, 40.0])),
        rope_rgba=_near(ROPE_RGBA, rng),
        box_rgba=_near(BOX_RGBA, rng),
        indicator_rgba=_near(INDICATOR_RGBA, rng),
        colour_noise=int(rng.integers(3, 11)),
        depth_noise_scale=float(rng.uniform(0.7, 1.6)),
        hole_fraction=float(rng.uniform(0.002, 0.03)),
        hole_patches=int(rng.integers(0, 7)),
    )


def _floor_colour(rng: np.random.Generator) -> tuple[float, float, float]:
    """A lab floor: grey, beige or wood-like, or blue-grey, never strongly saturated."""
    hue = rng.choice([rng.uniform(0.05, 0.12), rng.uniform(0.55, 0.65), rng.uniform(0.0, 1.0)])
    saturation = rng.uniform(0.0, 0.3)
    value = rng.uniform(0.25, 0.8)
    return tuple(float(c) for c in colorsys.hsv_to_rgb(hue, saturation, value))


def toward_tolerance_edge(appearance: Appearance, t: float) -> Appearance:
    """`appearance` with the rope's, box's and indicator's colours moved `t` of the way from where they
    are to the dim, shifted edge of the tolerance above, as a dimmer, tinted light moves what the
    camera sees of them: hue +HUE_TOLERANCE_DEG, saturation and value times the low ends of their
    scales (t = 1: at the edge; above 1: past it). The floor keeps its look."""
    def moved(rgba: Colour) -> Colour:
        h, s, v = colorsys.rgb_to_hsv(*rgba[:3])
        h = (h + t * HUE_TOLERANCE_DEG / 360.0) % 1.0
        s = min(1.0, max(0.0, s * (1.0 - t * (1.0 - SATURATION_SCALE[0]))))
        v = min(1.0, max(0.0, v * (1.0 - t * (1.0 - VALUE_SCALE[0]))))
        return (*(float(c) for c in colorsys.hsv_to_rgb(h, s, v)), rgba[3])

    return replace(appearance, rope_rgba=moved(appearance.rope_rgba), box_rgba=moved(appearance.box_rgba),
                   indicator_rgba=moved(appearance.indicator_rgba))


def _near(rgba: Colour, rng: np.random.Generator) -> Colour:
    h, s, v = colorsys.rgb_to_hsv(*rgba[:3])
    h = (h + rng.uniform(-HUE_TOLERANCE_DEG, HUE_TOLERANCE_DEG) / 360.0) % 1.0
    s = min(1.0, s * rng.uniform(*SATURATION_SCALE))
    v = min(1.0, v * rng.uniform(*VALUE_SCALE))
    return (*(float(c) for c in colorsys.hsv_to_rgb(h, s, v)), 1.0)


def _join(values) -> str:
    return " ".join(f"{float(v):.4g}" for v in values)
