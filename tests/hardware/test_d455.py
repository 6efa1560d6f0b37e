"""The D455 adapter over pyrealsense2's real pipeline, fed by recordings made with a software device.

No camera and no mock: frames go through rs.software_device into rs.recorder's .db3 file, and come
back through librealsense's playback device (rs.pipeline for real time), rs.align and the adapter's
capture thread. Waits are short (200 ms, 500 in order) so that the recovery path ends quickly;
every camera is closed, which joins its thread with a timeout.

A replay with real time off (IN_ORDER, as `deri run --replay` uses) must give back every recorded
frame once, in order. A real-time replay goes through rs.pipeline like a live camera and, like one,
may drop frames (its syncer can pair the late stream's first frames with the other's latest): those
tests check that what comes back is in order and exactly what was written, not that all of it does.
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from app.core.errors import UserError
from app.hardware.d455.camera import D455Camera, D455Settings, DepthFilters, choose_serial
from app.core.frames import Frame, Intrinsics
from app.hardware.interfaces import Clock
from app.hardware.d455.recording import DEFAULT_DEPTH_UNITS, synthetic_frame_index, synthetic_frames, write_recording

pytest.importorskip("pyrealsense2")

QUICK = D455Settings(warmup_s=0.0, wait_timeout_ms=200, timeouts_before_reset=2, reconnects=1)
IN_ORDER = D455Settings(  # a 0.5 s wait: a player thread that a loaded machine holds back is not the end
    warmup_s=0.0, wait_timeout_ms=500, timeouts_before_reset=2, reconnects=1, real_time=False
)
UNIT = DEFAULT_DEPTH_UNITS


def assert_in_order(indices: list[int], count: int) -> None:
    assert indices, "no frame came back"
    assert indices == sorted(set(indices)), "each recorded frame once, in order"
    assert set(indices) <= set(range(count))


def assert_every_frame(indices: list[int], count: int, first: int = 0) -> None:
    assert indices == list(range(first, count)), "every recorded frame once, in order"


def read_all(camera: D455Camera, limit: int = 200, pause_s: float = 0.0) -> tuple[list[Frame], UserError | None]:
    """Read until the camera raises (the recording ended) or `limit` reads."""
    frames = []
    for _ in range(limit):
        try:
            frames.append(camera.read())
        except UserError as error:
            return frames, error
        time.sleep(pause_s)
    return frames, None


@pytest.fixture
def recording(tmp_path):
    frames = synthetic_frames(12)
    path = tmp_path / "synthetic.db3"
    write_recording(path, frames, serial="111122223333", pace=False)
    return path, frames


def test_replay_gives_recorded_intrinsics_depth_and_colour(recording):
    path, written = recording
    class FixedClock(Clock):
        def now(self) -> float:
            return 42.0

        def sleep(self, seconds: float) -> None:
            pass

    with D455Camera.from_recording(path, IN_ORDER, clock=FixedClock()) as camera:
        assert camera.serial == "111122223333"
        frames, end = read_all(camera)
    assert all(f.timestamp == 42.0 for f in frames)  # stamped on the rig's clock
    assert end is not None and "the recording has ended" in str(end)  # a clear error, once it is read
    assert_every_frame([synthetic_frame_index(f) for f in frames], len(written))
    for got in frames:
        sent = written[synthetic_frame_index(got)]
        assert got.intrinsics == sent.intrinsics  # width, height, fx, fy, cx, cy from the file
        assert got.depth_m.dtype == np.float32 and got.depth_m.shape == sent.depth_m.shape
        assert np.abs(got.depth_m - sent.depth_m).max() <= UNIT  # metres, within one depth unit
        assert np.all(got.depth_m[:4, :4] == 0.0)  # no data stays 0
        assert got.rgb.dtype == np.uint8
        np.testing.assert_array_equal(got.rgb, sent.rgb)


def test_replay_aligns_depth_to_colour(tmp_path):
    # A D455-like pair: depth with its own, narrower geometry, 59 mm to the side of the colour camera.
    colour = Intrinsics(160, 120, 100.0, 100.0, 79.5, 59.5)
    depth = Intrinsics(128, 96, 70.0, 70.0, 63.5, 47.5)
    planes = [1.5 + 0.01 * n for n in range(8)]  # a wall facing the camera: same depth after alignment
    frames = [
        Frame(np.full((120, 160, 3), 10 * n, np.uint8), np.full((96, 128), z, np.float32), colour, 0.0)
        for n, z in enumerate(planes)
    ]
    path = tmp_path / "unaligned.db3"
    write_recording(path, frames, depth_intrinsics=depth, depth_to_colour_m=(-0.059, 0.0, 0.0), pace=False)
    with D455Camera.from_recording(path, IN_ORDER) as camera:
        got, _ = read_all(camera)
    assert_every_frame([synthetic_frame_index(f) for f in got], len(planes))
    for frame in got:
        z = planes[synthetic_frame_index(frame)]
        assert frame.intrinsics == colour
        assert frame.depth_m.shape == (120, 160)  # resampled onto the colour image
        valid = frame.depth_m > 0
        assert valid[20:100, 40:120].all()  # the middle sees the wall
        assert np.abs(frame.depth_m[valid] - z).max() <= UNIT


def test_in_order_replay_waits_for_a_slow_reader(tmp_path):
    written = synthetic_frames(5)
    path = tmp_path / "slow.db3"
    write_recording(path, written, pace=False)
    with D455Camera.from_recording(path, IN_ORDER) as camera:
        frames, _ = read_all(camera, pause_s=0.6)  # longer than a wait: a live camera would move on
    assert_every_frame([synthetic_frame_index(f) for f in frames], len(written))


def test_real_time_replay_returns_fresh_consistent_frames(tmp_path):
    written = synthetic_frames(30)
    path = tmp_path / "paced.db3"
    write_recording(path, written, pace=True)  # 1 s at 30 fps, stamped as a live camera would be
    with D455Camera.from_recording(path, QUICK) as camera:
        frames, _ = read_all(camera, limit=5)
    indices = [synthetic_frame_index(f) for f in frames]
    assert len(indices) >= 2
    assert indices == sorted(set(indices))  # each read gets a newer frame, never one seen before
    for frame in frames:  # depth and colour of one read come from the same recorded frame
        sent = written[synthetic_frame_index(frame)]
        assert np.abs(frame.depth_m - sent.depth_m).max() <= UNIT


def test_stream_that_stops_goes_through_recovery_then_a_clear_error(tmp_path):
    written = synthetic_frames(12)
    path = tmp_path / "short.db3"
    write_recording(path, written, pace=True)  # real-time replay needs a recording made in real time
    settings = QUICK
    camera = D455Camera.from_recording(path, settings)
    try:
        # In real time a read returns the latest frame while it is fresh: pause so that the stream
        # runs out (at most 1000 x 20 ms, far beyond the recovery budget of a few waits).
        frames, error = read_all(camera, limit=1000, pause_s=0.02)
    finally:
        camera.close()
    assert not camera._thread.is_alive()
    assert error is not None, "the end of the recording must end read() with a UserError"
    assert path.name in str(error) and "reconnect" in str(error)
    assert 1 <= len(frames) and all(0 <= synthetic_frame_index(f) < len(written) for f in frames)
    stats = camera.stats
    # Each round of consecutive timeouts led to a reconnect, until the tries ran out.
    assert stats.reconnects == settings.reconnects
    assert stats.timeouts >= settings.timeouts_before_reset * (settings.reconnects + 1)
    # A reconnect resumes where the recording stopped: no frame comes back a second time.
    assert stats.frames <= len(written)


def test_warm_up_drops_the_first_second(recording):
    path, written = recording
    settings = D455Settings(warmup_s=0.1, wait_timeout_ms=1000, timeouts_before_reset=2, reconnects=0, real_time=False)
    with D455Camera.from_recording(path, settings) as camera:
        frames, _ = read_all(camera)
        assert camera.stats.dropped_warmup == 3  # round(0.1 s x 30 fps)
    assert_every_frame([synthetic_frame_index(f) for f in frames], len(written), first=3)


def test_post_processing_filters_run_on_replayed_depth(tmp_path):
    written = synthetic_frames(12)
    for frame in written:
        frame.depth_m[20:23, 30:33] = 0.0  # a hole in the middle, with depth all around it
    path = tmp_path / "holes.db3"
    write_recording(path, written, pace=False)
    settings = D455Settings(
        warmup_s=0.0,
        wait_timeout_ms=1000,  # no reconnect to fall back on: room for a loaded machine
        timeouts_before_reset=2,
        reconnects=0,
        real_time=False,
        filters=DepthFilters(spatial=True, temporal=True, hole_filling=True),
    )
    with D455Camera.from_recording(path, settings) as camera:
        frames, _ = read_all(camera)
    assert_every_frame([synthetic_frame_index(f) for f in frames], len(written))
    last = frames[-1]
    assert last.depth_m.shape == written[-1].depth_m.shape
    assert np.all(last.depth_m[20:23, 30:33] > 0)  # hole filling filled the hole
    assert np.abs(np.median(last.depth_m) - np.median(written[-1].depth_m)) < 0.02


def test_several_cameras_at_once(tmp_path):
    # Different sizes, so that a frame from the wrong recording would show.
    written = {"000000000001": synthetic_frames(10, width=80, height=60), "000000000002": synthetic_frames(14)}
    paths = {}
    for serial, frames in written.items():
        paths[serial] = tmp_path / f"{serial}.db3"
        write_recording(paths[serial], frames, serial=serial, pace=False)
    cameras = {serial: D455Camera.from_recording(path, IN_ORDER) for serial, path in paths.items()}
    results: dict[str, list[Frame]] = {}

    def drain(serial: str) -> None:
        results[serial] = read_all(cameras[serial])[0]

    threads = [threading.Thread(target=drain, args=(s,)) for s in cameras]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=30)
    finally:
        for camera in cameras.values():
            camera.close()
    assert {s: c.serial for s, c in cameras.items()} == {s: s for s in paths}
    for serial, frames in written.items():
        got = results[serial]
        assert_every_frame([synthetic_frame_index(f) for f in got], len(frames))
        for frame in got:
            sent = frames[synthetic_frame_index(frame)]
            assert frame.intrinsics == sent.intrinsics
            assert np.abs(frame.depth_m - sent.depth_m).max() <= UNIT


def test_replay_of_another_cameras_recording_is_refused(recording):
    path, _ = recording
    with pytest.raises(UserError, match="recorded from camera 111122223333"):
        D455Camera("999", IN_ORDER, replay=path)


def test_missing_recording_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="no such file"):
        D455Camera.from_recording(tmp_path / "absent.db3", IN_ORDER)


def test_recording_must_be_db3(tmp_path):
    with pytest.raises(UserError, match=".db3"):
        write_recording(tmp_path / "x.bag", synthetic_frames(1), pace=False)


def test_absent_serial_says_what_is_connected():
    # No camera on this machine: the adapter's own enumeration finds none and says so.
    with pytest.raises(UserError) as caught:
        D455Camera("123456789012", QUICK)
    message = str(caught.value)
    assert "123456789012" in message and "no RealSense camera is connected" in message


def test_absent_serial_lists_the_serials_present():
    with pytest.raises(UserError, match="123 is not connected; connected: 111, 222"):
        choose_serial("123", ["111", "222"])
    with pytest.raises(UserError, match="several RealSense cameras are connected"):
        choose_serial(None, ["111", "222"])
    assert choose_serial(None, ["111"]) == "111"
    assert choose_serial("222", ["111", "222"]) == "222"


def test_cameras_command_without_a_camera():
    result = subprocess.run(
        [sys.executable, "-c", "from app.cli.main import main; main()", "hw", "cameras"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "No RealSense camera is connected" in result.stdout


def test_recording_of_rendered_frames_replays_them(tmp_path, settings):
    """Frames of the MuJoCo camera (848 x 480, D455-like noise and holes) survive the round trip."""
    from app.rig.rig import RigRequest
    from app.rig.devices import open_episode

    rig = open_episode(RigRequest(fake=True, n_agents=1), settings, seed=5)
    try:
        rendered = [rig.agents[0].camera.read() for _ in range(4)]
    finally:
        rig.close()
    path = tmp_path / "rendered.db3"
    write_recording(path, rendered, serial="000000000455", pace=False)
    with D455Camera.from_recording(path, IN_ORDER) as camera:
        got, _ = read_all(camera)
    assert len(got) == len(rendered)
    for frame, sent in zip(got, rendered):
        assert frame.intrinsics.width == 848 and frame.intrinsics.height == 480
        assert frame.intrinsics.fx == pytest.approx(sent.intrinsics.fx, rel=1e-6)
        assert frame.intrinsics.cx == pytest.approx(sent.intrinsics.cx, rel=1e-6)
        assert np.abs(frame.depth_m - sent.depth_m).max() <= UNIT
        assert np.array_equal(frame.depth_m == 0, sent.depth_m == 0)
        np.testing.assert_array_equal(frame.rgb, sent.rgb)


def test_a_file_that_is_not_a_recording_is_one_clear_error(tmp_path):
    path = tmp_path / "garbage.db3"
    path.write_bytes(b"not a rosbag2 database" * 100)
    with pytest.raises(UserError, match="garbage.db3") as caught:
        D455Camera.from_recording(path, IN_ORDER)
    assert "\n" not in str(caught.value)
