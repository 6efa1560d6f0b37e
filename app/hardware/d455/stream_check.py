"""How well a RealSense camera streams right now: the frame rate its reads get and how much of each
depth image holds data (`deri hw cameras --test`).

A D455 on a USB 2 port, a loose cable or a busy bus shows as a frame rate below the configured one;
a covered lens, a scene too close (under the D455's minimum depth of about 0.4 m, Intel's D455
datasheet) or a dark, textureless one as a low depth fill.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from app.core.errors import UserError
from app.hardware.interfaces import RGBDCamera


@dataclass(frozen=True)
class StreamCheck:
    camera: str  # what was read: "camera 215122251234", "replay of left.db3 (camera ...)"
    width: int
    height: int
    frames: int  # distinct frames read
    rate_hz: float  # frames per second between the first frame read and the last
    fill_mean: float  # fraction of depth pixels with data, over the frames read
    fill_min: float  # the emptiest frame's
    error: str | None = None  # why the camera stopped giving frames before the time was up


def check_stream(camera: RGBDCamera, seconds: float, name: str) -> StreamCheck:
    """Read `camera` for `seconds` (each read returns a frame not returned before)."""
    fills: list[float] = []
    first = last = None
    shape = (0, 0)
    error = None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            frame = camera.read()
        except UserError as exc:  # it stopped (a replay ended, a camera went away): report what came
            error = str(exc)
            break
        now = time.monotonic()
        first = now if first is None else first
        last = now
        depth = np.asarray(frame.depth_m)
        shape = depth.shape
        fills.append(float(np.count_nonzero(np.isfinite(depth) & (depth > 0)) / max(depth.size, 1)))
    rate = (len(fills) - 1) / (last - first) if len(fills) > 1 and last > first else 0.0
    return StreamCheck(name, int(shape[1]) if len(shape) > 1 else 0, int(shape[0]) if shape else 0, len(fills),
                       rate, float(np.mean(fills)) if fills else 0.0, float(np.min(fills)) if fills else 0.0, error)


def check_streams(cameras: list[tuple[str, RGBDCamera]], seconds: float) -> list[StreamCheck]:
    """Every camera at once, each read in its own thread, as a run reads them (the USB bus is shared)."""
    results: list[StreamCheck | None] = [None] * len(cameras)

    def measure(i: int, name: str, camera: RGBDCamera) -> None:
        results[i] = check_stream(camera, seconds, name)

    threads = [threading.Thread(target=measure, args=(i, name, camera), name=f"check-{name}", daemon=True)
               for i, (name, camera) in enumerate(cameras)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return [r for r in results if r is not None]
