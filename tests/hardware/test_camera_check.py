"""`deri hw cameras --test` over pyrealsense2's real pipeline, fed by recordings made with a software
device (as tests/hardware/test_d455.py does): frames, frame rate and depth fill per camera."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from app.core.frames import Frame
from app.hardware.d455.camera import D455Camera, D455Settings
from app.hardware.d455.recording import synthetic_frames, write_recording
from app.hardware.d455.stream_check import check_stream

pytest.importorskip("pyrealsense2")


def recording(path, count: int, empty_columns: int, serial: str):
    """Frames whose depth is empty in the first `empty_columns` of 64 columns (the corner hole included),
    written at 30 Hz, so that a real-time replay plays them at that rate."""
    frames = []
    for f in synthetic_frames(count):
        depth = f.depth_m.copy()
        depth[:, :empty_columns] = 0.0
        frames.append(Frame(f.rgb, depth, f.intrinsics, f.timestamp))
    write_recording(path, frames, serial=serial, pace=True)
    return path


def deri(*args, timeout=180):
    return subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=dict(os.environ, COLUMNS="250"))


def test_the_depth_fill_of_a_replay_is_what_was_recorded(tmp_path):
    path = recording(tmp_path / "quarter.db3", 45, 16, "111100001111")
    settings = D455Settings(warmup_s=0.0, wait_timeout_ms=200, timeouts_before_reset=2, reconnects=1)
    with D455Camera.from_recording(path, settings) as camera:
        check = check_stream(camera, 1.0, camera.description)
    assert check.frames >= 2 and check.rate_hz > 0
    assert (check.width, check.height) == (64, 48)
    assert check.fill_mean == pytest.approx(0.75) and check.fill_min == pytest.approx(0.75)


def test_a_replay_that_ends_is_reported_with_what_came(tmp_path):
    path = recording(tmp_path / "short.db3", 15, 0, "111100002222")
    settings = D455Settings(warmup_s=0.0, wait_timeout_ms=200, timeouts_before_reset=2, reconnects=1)
    with D455Camera.from_recording(path, settings) as camera:
        check = check_stream(camera, 30.0, camera.description)
    assert 1 <= check.frames <= 15 and check.error is not None
    corner = 16 / (64 * 48)  # synthetic_frames' hole
    assert check.fill_mean == pytest.approx(1 - corner)


def test_hw_cameras_test_reports_each_cameras_frame_rate_and_depth_fill(tmp_path):
    half = recording(tmp_path / "half.db3", 60, 32, "222200001111")
    full = recording(tmp_path / "full.db3", 60, 0, "222200002222")
    done = deri("hw", "cameras", "--test", "--seconds", 1, "--replay", half, "--replay", full)
    assert done.returncode == 0, done.stderr
    rows = {line.split("│")[1].strip(): line for line in done.stdout.splitlines() if "replay of" in line}
    assert set(rows) == {"replay of half.db3 (camera 222200001111)", "replay of full.db3 (camera 222200002222)"}
    half_row = [c.strip() for c in rows["replay of half.db3 (camera 222200001111)"].split("│")]
    assert half_row[2] == "64 x 48" and int(half_row[3]) >= 2 and float(half_row[4]) > 0
    assert half_row[5] == "50.0 %" and half_row[6] == "50.0 %"
    full_row = [c.strip() for c in rows["replay of full.db3 (camera 222200002222)"].split("│")]
    assert full_row[5] == f"{100 * (1 - 16 / 3072):.1f} %"


def test_hw_cameras_test_without_a_camera_is_one_line():
    done = deri("hw", "cameras", "--test")
    assert done.returncode == 1
    [line] = [line for line in done.stderr.splitlines() if line.strip()]
    assert "no RealSense camera is connected" in line


def test_a_replay_without_test_is_one_line(tmp_path):
    done = deri("hw", "cameras", "--replay", tmp_path / "x.db3")
    assert done.returncode == 1 and "add --test" in done.stderr
