"""HSV thresholds fitted from difference masks: the empty floor, then rope, box and indicator
placed one at a time, each frame compared with the one before it; the glove step, the empty floor
and then a gloved hand held in view (the human partner's cue, app/control/human_activity.py).

The new item's pixels are those that changed. Their hues are taken around their circular mean
(red wraps past 0/179), the range is that of the core (pixels near the median hue) widened by a
margin, and saturation, value and chroma floors sit below the item's darkest few percent (its shaded
sides); the saturation floor also stays above the empty floor's, so that the floor never passes.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.core.errors import UserError
from app.perception.segmentation import ColourThresholds, HSVRange

CHANGE_LEVEL = 40  # per-channel difference (0-255) that counts as "changed"
MIN_PIXELS = 6  # the 5 cm indicator disc covers 10-25 pixels from 3 m
CORE_HUE = 12  # hue units either side of the median that count as the item's own colour
HUE_MARGIN = 5
LOW_SHARE = 0.6  # floors at this share of the core's darkest and palest few percent (shaded sides)
ITEMS = ("rope", "object", "indicator")
# Of a scene without a glove, the share of pixels the glove's range may take: a quarter of what counts
# as a hand in view (12 of a 212 x 120 view, app/control/human_activity.py), so the scene alone never is.
GLOVE_FALSE_SHARE = 0.25 * 12 / (212 * 120)


@dataclass(frozen=True)
class FittedRange:
    range: HSVRange
    mask: np.ndarray  # the difference mask it was fitted to
    n_pixels: int


def difference_mask(before_rgb: np.ndarray, after_rgb: np.ndarray) -> np.ndarray:
    """Pixels that changed between two frames."""
    # Camera noise moves a channel by a few levels, far below CHANGE_LEVEL: no morphological clean-up,
    # which would erase a far indicator (10-20 pixels) altogether.
    diff = np.abs(after_rgb.astype(np.int16) - before_rgb.astype(np.int16)).max(axis=2)
    return diff > CHANGE_LEVEL


def fit_range(after_rgb: np.ndarray, mask: np.ndarray, background_rgb: np.ndarray, name: str) -> HSVRange:
    """An HSV range covering the masked pixels of `after_rgb` and not the background's pixels."""
    if np.count_nonzero(mask) < MIN_PIXELS:
        raise UserError(f"colour thresholds: the {name} changed only {np.count_nonzero(mask)} pixels; "
                        "is it in the camera's view?")
    hsv = cv2.cvtColor(after_rgb, cv2.COLOR_RGB2HSV)[mask].astype(np.float64)
    angle = hsv[:, 0] * (2 * np.pi / 180)
    mean = np.arctan2(np.sin(angle).mean(), np.cos(angle).mean()) * 180 / (2 * np.pi)
    offset = (hsv[:, 0] - mean + 90) % 180 - 90  # hues relative to the mean, in [-90, 90)
    # Outline pixels mix the item with what lies behind it, and their hues fall in between: the
    # range comes from the core, the pixels near the median hue.
    centre = np.median(offset)
    core = np.abs(offset - centre) <= CORE_HUE
    lo_off, hi_off = np.percentile(offset[core], [1, 99])
    lo = int(np.floor(mean + lo_off - HUE_MARGIN)) % 180
    hi = int(np.ceil(mean + hi_off + HUE_MARGIN)) % 180
    sat, val = hsv[core, 1], hsv[core, 2]
    chroma = sat * val / 255
    floor_sat = np.percentile(cv2.cvtColor(background_rgb, cv2.COLOR_RGB2HSV)[..., 1], 99.9)
    return HSVRange(
        (lo, hi),
        sat_min=int(np.clip(max(LOW_SHARE * np.percentile(sat, 2), floor_sat + 10), 0, 255)),
        val_min=int(np.clip(LOW_SHARE * np.percentile(val, 2), 0, 255)),
        chroma_min=int(np.clip(LOW_SHARE * np.percentile(chroma, 2), 0, 255)),
    )


def fit_thresholds(empty: np.ndarray, with_rope: np.ndarray, with_box: np.ndarray, with_indicator: np.ndarray,
                   hand: HSVRange = ColourThresholds().hand) -> tuple[ColourThresholds, dict[str, np.ndarray]]:
    """Thresholds for rope, box and indicator from four frames (RGB), and the masks they came from.
    The glove range is not fitted here (no glove is placed): it is kept as given (fit_glove)."""
    frames = [empty, with_rope, with_box, with_indicator]
    masks, ranges = {}, {}
    for name, before, after in zip(ITEMS, frames[:-1], frames[1:]):
        masks[name] = difference_mask(before, after)
        ranges[name] = fit_range(after, masks[name], empty, name)
    return ColourThresholds(rope=ranges["rope"], object=ranges["object"], indicator=ranges["indicator"],
                            hand=hand), masks


def fit_glove(empty: np.ndarray, with_glove: np.ndarray, scene: np.ndarray) -> tuple[HSVRange, np.ndarray, int]:
    """The glove's range from the empty floor and the floor with a gloved hand held in view, as the
    other colours are fitted; and how many pixels of `scene` (rope, box and indicator in view, no
    glove) the range takes for a glove, which must stay below what counts as a hand in view."""
    mask = difference_mask(empty, with_glove)
    glove = fit_range(with_glove, mask, empty, "glove")
    glove = HSVRange(glove.hue, glove.sat_min, glove.val_min)  # the calibration file keeps hue, saturation, value
    hsv = cv2.cvtColor(scene, cv2.COLOR_RGB2HSV)
    false_pixels = int(np.count_nonzero(glove.mask(hsv)))
    if false_pixels > GLOVE_FALSE_SHARE * hsv.shape[0] * hsv.shape[1]:
        raise UserError(f"glove colour: with no glove in view, {false_pixels} pixels of the scene pass as glove "
                        "(the rope, box or floor has its colour); a glove of another colour is needed")
    return glove, mask, false_pixels


def overlay(rgb: np.ndarray, masks: dict[str, np.ndarray]) -> np.ndarray:
    """The frame with each mask tinted: rope red, object green, indicator blue."""
    tints = {"rope": (255, 0, 0), "object": (0, 255, 0), "indicator": (0, 80, 255), "glove": (255, 255, 0)}
    out = rgb.astype(np.float32)
    for name, mask in masks.items():
        out[mask] = 0.45 * out[mask] + 0.55 * np.array(tints[name], dtype=np.float32)
    return out.astype(np.uint8)
