"""The planned grasp and pull drawn over the camera image the decision was made from, for the operator
to look at before saying yes (`deri run --confirm step`, `--plan-only`).

The points are in the agent's base frame; the calibration's T_base_cam takes them into the camera,
the frame's intrinsics onto its pixels. The PNG is written whole (a temporary file, then a rename)
before the question is asked.
"""

from __future__ import annotations

import os
import textwrap
from pathlib import Path

import cv2
import numpy as np

from app.core.frames import Frame
from app.perception.geometry import project, transform

GRASP_COLOUR = (40, 220, 40)  # RGB
PULL_COLOUR = (255, 0, 255)  # magenta: the ropes are orange
TEXT_COLOUR = (255, 255, 255)


def plan_pixels(frame: Frame, T_base_cam: np.ndarray, points_base: np.ndarray) -> np.ndarray:
    """Pixels (N x 2) of base-frame points; NaN for a point behind the camera."""
    cam = transform(np.linalg.inv(T_base_cam), np.atleast_2d(points_base))
    pixels = np.full((len(cam), 2), np.nan)
    ahead = cam[:, 2] > 1e-3
    if ahead.any():
        pixels[ahead] = project(cam[ahead], frame.intrinsics)
    return pixels


def draw_plan(frame: Frame, T_base_cam: np.ndarray, grasp_base: np.ndarray | None, pull_base: list[np.ndarray],
              caption: list[str], path: Path) -> Path:
    """Write the camera image with the grasp (a green ring; none for a rope end already held) and the
    pull path (magenta arrows to where the rope is let go) over it, and `caption` above; returns path."""
    image = np.ascontiguousarray(frame.rgb[..., :3], dtype=np.uint8).copy()
    points = ([np.asarray(grasp_base, dtype=float)] if grasp_base is not None else []) + \
        [np.asarray(p, dtype=float) for p in pull_base]
    pixels = plan_pixels(frame, T_base_cam, np.array(points)) if points else np.zeros((0, 2))
    scale = max(1, round(image.shape[1] / 640))
    inside = [tuple(int(round(v)) for v in p) if np.all(np.isfinite(p)) else None for p in pixels]
    for a, b in zip(inside, inside[1:]):
        if a is not None and b is not None:
            cv2.arrowedLine(image, a, b, PULL_COLOUR, 2 * scale, cv2.LINE_AA, tipLength=0.08)
    if grasp_base is not None and inside and inside[0] is not None:
        cv2.circle(image, inside[0], 9 * scale, GRASP_COLOUR, 2 * scale, cv2.LINE_AA)
        _label(image, "grasp", inside[0], GRASP_COLOUR, scale)
    if len(inside) > (1 if grasp_base is not None else 0) and inside[-1] is not None:
        _label(image, "let go", inside[-1], PULL_COLOUR, scale)
    caption = [piece for line in caption for piece in textwrap.wrap(line, 100)]
    band = 22 * scale * len(caption) + 8 * scale
    canvas = np.zeros((image.shape[0] + band, image.shape[1], 3), dtype=np.uint8)
    canvas[band:] = image
    for i, line in enumerate(caption):
        cv2.putText(canvas, line, (6 * scale, 20 * scale * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale,
                    TEXT_COLOUR, scale, cv2.LINE_AA)
    path.parent.mkdir(parents=True, exist_ok=True)
    ok, encoded = cv2.imencode(".png", cv2.cvtColor(canvas, cv2.COLOR_RGB2BGR))
    if not ok:
        raise OSError(f"cannot encode the plan image {path}")
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        tmp.write_bytes(encoded.tobytes())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _label(image: np.ndarray, text: str, at: tuple[int, int], colour, scale: int) -> None:
    x, y = at
    cv2.putText(image, text, (x + 10 * scale, y - 8 * scale), cv2.FONT_HERSHEY_SIMPLEX, 0.5 * scale, colour, scale,
                cv2.LINE_AA)
