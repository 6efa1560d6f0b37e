"""What each device says it is: the UR controller's serial number and model, a RealSense camera's
serial, name and firmware, read from the devices themselves (not from the rig config), so that a
study record names the arms and cameras that really took part.

The UR controller answers over its Dashboard Server (port 29999: `get serial number`, `get robot
model`, `PolyscopeVersion`; UR's Dashboard Server manual), through ur-rtde's DashboardClient. A
RealSense camera is enumerated by librealsense without starting a stream; a recording names the
camera it was made with in its device info.
"""

from __future__ import annotations

from pathlib import Path
from collections.abc import Callable

from app.core.errors import UserError


def _answer(call: Callable[[], object]) -> str:
    try:
        return str(call()).strip() or "?"
    except RuntimeError:  # ur-rtde's error for a dashboard that does not answer a command
        return "?"


def ur_controller_identity(host: str) -> dict:
    """{"host", "serial", "model", "software"} as the controller at `host` reports them; a
    `ControllerUnreachable` (one line) when it does not answer."""
    import dashboard_client

    from app.hardware.ur5e.arm import probe_controller

    probe_controller(host)  # a wrong address is one line here, never a wait inside ur-rtde
    dashboard = dashboard_client.DashboardClient(host)
    try:
        dashboard.connect()
        return {"host": host, "serial": _answer(dashboard.getSerialNumber), "model": _answer(dashboard.getRobotModel),
                "software": _answer(dashboard.polyscopeVersion)}
    except RuntimeError as exc:
        raise UserError(f"the UR controller at {host} did not answer its dashboard: {exc}") from None
    finally:
        dashboard.disconnect()


def realsense_identity(serial: str | None, replay: str | None = None) -> dict:
    """{"serial", "name", "firmware"} of the camera a run opens (the one with `serial`, or the only
    one connected), or of the camera a recording `replay` was made with ("replay": its file name)."""
    import pyrealsense2 as rs

    from app.hardware.d455.camera import choose_serial, connected_cameras

    if replay is not None:
        path = Path(replay)
        if not path.is_file():
            raise UserError(f"--replay {path}: no such file")
        context = rs.context()
        try:
            device = context.load_device(str(path))
        except RuntimeError as exc:
            raise UserError(f"--replay {path}: not a RealSense recording ({exc})") from None
        try:
            def info(key) -> str:
                return device.get_info(key) if device.supports(key) else "?"

            return {"serial": info(rs.camera_info.serial_number), "name": info(rs.camera_info.name),
                    "firmware": info(rs.camera_info.firmware_version), "replay": path.name}
        finally:
            context.unload_device(str(path))
    cameras = connected_cameras()
    chosen = choose_serial(serial, [c.serial for c in cameras])
    camera = next(c for c in cameras if c.serial == chosen)
    return {"serial": camera.serial, "name": camera.name, "firmware": camera.firmware}
