"""HSV colour thresholds and depth validity: each pixel labelled as the paper's maps want them.

Labels (Section III-A): 0 other, 1 rope, 2 object, 3 position indicator (4, the grasp point, is
drawn in by the policy). Hues use OpenCV's 0-179 scale.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.hardware.interfaces import Frame

OTHER, ROPE, OBJECT, INDICATOR = 0, 1, 2, 3


@dataclass(frozen=True)
class HSVRange:
    hue: tuple[int, int]
    sat_min: int
    val_min: int

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        lo, hi = self.hue
        in_hue = (h >= lo) & (h <= hi) if lo <= hi else (h >= lo) | (h <= hi)  # wraps past red
        return in_hue & (s >= self.sat_min) & (v >= self.val_min)


@dataclass(frozen=True)
class ColourThresholds:
    """Defaults fit the fake world's orange rope, green box, magenta indicator and blue gloves."""

    rope: HSVRange = HSVRange((4, 18), 140, 60)
    object: HSVRange = HSVRange((50, 80), 110, 40)
    indicator: HSVRange = HSVRange((135, 165), 120, 50)
    hand: HSVRange = HSVRange((100, 125), 120, 50)  # a human partner's gloves; not one of the paper's labels


def segment(frame: Frame, thresholds: ColourThresholds) -> np.ndarray:
    """Label image (H x W, uint8) of the frame."""
    hsv = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV)
    labels = np.zeros(frame.rgb.shape[:2], dtype=np.uint8)
    labels[thresholds.rope.mask(hsv)] = ROPE
    labels[thresholds.object.mask(hsv)] = OBJECT
    labels[thresholds.indicator.mask(hsv)] = INDICATOR
    return labels


def hand_mask(frame: Frame, thresholds: ColourThresholds) -> np.ndarray:
    """Pixels of a human partner's (gloved) hand."""
    return thresholds.hand.mask(cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2HSV))
