"""`deri hw cameras`: the RealSense cameras connected to this machine; with --test, how well each streams.

pyrealsense2 is imported when the command runs, not when the CLI starts (it loads libusb and
enumerates USB, which costs time every other command would pay).
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from app.core.errors import UserError

LOW_FILL = 0.5  # below half the depth image with data, the scene or the lens needs a look


def cameras(
    test: bool = typer.Option(False, "--test", help="Grab frames from every camera at once for --seconds and report "
                                                    "each one's frame rate and depth fill."),
    seconds: float = typer.Option(3.0, "--seconds", min=0.5, max=60.0, help="How long --test reads each camera."),
    replay: list[Path] = typer.Option([], "--replay", help="With --test: test this recording (.db3) as a camera, "
                                                           "played in real time; once per file."),
) -> None:
    """List connected RealSense cameras with serial, firmware and USB type; with --test, measure each one."""
    from app.hardware.d455.camera import connected_cameras

    from app.cli.common import console

    if replay and not test:
        raise UserError("--replay names recordings to test: add --test")
    found = [] if replay else connected_cameras()
    if not replay:
        if not found:
            if test:
                raise UserError("no RealSense camera is connected: nothing to test (check the USB 3 cable)")
            console.print("No RealSense camera is connected.")
            return
        table = Table(title="RealSense cameras")
        for column in ("serial", "model", "firmware", "USB"):
            table.add_column(column)
        for camera in found:
            usb = camera.usb_type
            # A D455 on USB 2 streams only low resolutions and rates: say so where it is plugged.
            note = " (USB 2: use a USB 3 port)" if usb.startswith("2") else ""
            table.add_row(camera.serial, camera.name, camera.firmware, usb + note)
        console.print(table)
    if test:
        _test(console, [c.serial for c in found], replay, seconds)


def _test(console, serials: list[str], replays: list[Path], seconds: float) -> None:
    from app.hardware.d455.camera import D455Camera, D455Settings
    from app.hardware.d455.stream_check import check_streams
    from app.rig.rig import run_all

    settings = D455Settings()
    opened: list[tuple[str, D455Camera]] = []
    try:
        for serial in serials:
            opened.append((f"camera {serial}", D455Camera(serial, settings)))
        for path in replays:  # no warm-up to drop: a recording's first frames are as good as its last
            camera = D455Camera.from_recording(path, D455Settings(warmup_s=0.0))
            opened.append((camera.description, camera))
        console.print(f"reading {len(opened)} camera(s) for {seconds:g} s ...")
        checks = check_streams(opened, seconds)
    finally:
        run_all([camera.close for _, camera in opened], reraise=False)
    table = Table(title=f"camera test, {seconds:g} s, configured {settings.width} x {settings.height} at "
                        f"{settings.fps} Hz")
    for column in ("camera", "image", "frames", "frame rate (Hz)", "depth fill mean", "depth fill min", "note"):
        table.add_column(column, justify="right")
    for check in checks:
        notes = []
        if check.error:
            notes.append(f"stopped early: {check.error}")
        if check.frames > 1 and check.rate_hz < 0.9 * settings.fps and not check.error:
            notes.append(f"below {settings.fps} Hz: a USB 2 port or a busy bus?")
        if check.frames and check.fill_mean < LOW_FILL:
            notes.append("little depth: lens covered, scene too close (< 0.4 m) or dark?")
        table.add_row(check.camera, f"{check.width} x {check.height}", str(check.frames), f"{check.rate_hz:.1f}",
                      f"{100 * check.fill_mean:.1f} %", f"{100 * check.fill_min:.1f} %", "; ".join(notes) or "ok")
    console.print(table)
    if any(check.frames == 0 for check in checks):
        dead = ", ".join(check.camera for check in checks if check.frames == 0)
        raise UserError(f"no frame came from {dead}")
