"""`deri hw ...`: check the lab's hardware; `deri sim-controller`: serve an emulated UR controller.

Hardware libraries (ur_rtde) are imported inside the commands, so `deri --help` and the other
commands never load them.
"""

from __future__ import annotations

import sys
import time
from enum import Enum
from typing import Optional

import numpy as np
import typer
from rich.table import Table

from app.cli.common import console
from app.core.errors import UserError
from app.core.ur5e import DASHBOARD_PORT, ROBOTIQ_PORT, RTDE_PORT, SCRIPT_PORT

hw_app = typer.Typer(add_completion=False, help="Check the lab's hardware: UR5e arms, RealSense cameras.")


class RobotKind(str, Enum):
    ur5e = "ur5e"


@hw_app.command()
def check(
    robot: RobotKind = typer.Option(RobotKind.ur5e, "--robot", help="Robot type."),
    host: str = typer.Option(..., "--host", help="The robot controller's IP address or host name."),
    move: bool = typer.Option(False, "--move", help="Also make a small test motion (10 mm up and back, or down "
                                                    "and back at the top of the reach) and test the gripper."),
    gripper: bool = typer.Option(True, "--gripper/--no-gripper",
                                 help="With --move, also open, close and open the Robotiq gripper and read "
                                      "its position back."),
    yes: bool = typer.Option(False, "--yes", help="Confirm the test motion without asking."),
    distance: float = typer.Option(0.01, "--distance", min=0.001, max=0.05, help="Test motion length (m)."),
    speed: float = typer.Option(0.05, "--speed", min=0.005, max=0.1, help="Test motion speed (m/s)."),
) -> None:
    """Print the robot's modes, joints and TCP; with --move, a capped test motion and its tracking error,
    and the gripper's open, close and read-back."""
    _device_libraries_quiet()
    _check(host, move, yes, distance, speed, gripper)


def _device_libraries_quiet() -> None:
    """ur-rtde's own console lines go to the hardware log (silent here) for the rest of the command, so
    that a fault is the one line (its threads may print while the arm is released on the way out)."""
    import logging

    from app.hardware.library_output import redirect_library_output

    redirect_library_output(logging.getLogger("app.hardware.ur_rtde"))


def _check(host: str, move: bool, yes: bool, distance: float, speed: float, gripper: bool = True) -> None:
    from app.hardware.ur5e.arm import read_status

    status = read_status(host)
    table = Table(title=f"UR5e at {host}", show_header=False)
    table.add_row("serial / PolyScope", f"{status.serial} / {status.version}")
    table.add_row("robot mode", status.robot_mode)
    table.add_row("safety mode", status.safety_mode)
    table.add_row("control program running", "yes" if status.program_running else "no")
    table.add_row("joints (deg)", " ".join(f"{np.degrees(q):.1f}" for q in status.q))
    table.add_row("TCP xyz (m)", " ".join(f"{v:.4f}" for v in status.tcp_pose[:3]))
    table.add_row("TCP rotation vector (rad)", " ".join(f"{v:.4f}" for v in status.tcp_pose[3:]))
    console.print(table)
    if move:
        _test_motion(host, distance, speed, yes, gripper)


def check_motion_guard(speed: float):
    """The guard of the test motion: anywhere in the UR5e's reach above its floor, so that the check works
    from wherever the arm stands (UR's home pose puts the tool outside a run's workspace box), at the
    test's speed and a gentle acceleration; the run's caps still bound both."""
    from app.core.settings import Settings
    from app.core.workspace import Workspace
    from app.hardware.motion_guard import MotionGuard

    settings = Settings()
    return MotionGuard(Workspace.whole_reach(), max_speed=min(speed, settings.max_speed),
                       max_acceleration=min(0.5, settings.max_acceleration))


def _test_motion(host: str, distance: float, speed: float, yes: bool, gripper: bool = True) -> None:
    from app.hardware.ur5e.arm import open_ur5e

    guard = check_motion_guard(speed)
    if not yes and not sys.stdin.isatty():
        raise UserError("the test motion needs confirmation: add --yes (no terminal to ask on)")
    also = " and open, close and open its gripper" if gripper else ""
    if not yes and not typer.confirm(f"Move the UR5e at {host} {1000 * distance:.0f} mm and back at "
                                     f"{1000 * speed:.0f} mm/s{also}? Keep the emergency stop at hand"):
        raise UserError("test motion not confirmed; nothing moved")
    with open_ur5e(host, guard) as arm:
        start = arm.tcp_pose()
        direction = _test_direction(guard, start, distance)
        there = start.copy()
        there[2, 3] += direction * distance
        rows = []
        for name, goal, begin in (("up" if direction > 0 else "down", there, start), ("back", start, there)):
            trace: list[np.ndarray] = []
            arm.on_poll = lambda T, q: trace.append(T[:3, 3])
            arm.move_linear(goal, speed)
            rows.append((name, _line_deviation(trace, begin[:3, 3], goal[:3, 3]),
                         1000 * float(np.linalg.norm(arm.tcp_pose()[:3, 3] - goal[:3, 3]))))
        arm.on_poll = None
    table = Table(title=f"test motion, {1000 * distance:.0f} mm at {1000 * speed:.0f} mm/s")
    for column in ("move", "max tracking error (mm)", "final error (mm)"):
        table.add_column(column, justify="right")
    for name, worst, final in rows:
        table.add_row(name, f"{worst:.2f}", f"{final:.2f}")
    console.print(table)
    if gripper:
        _test_gripper(host)


def _test_direction(guard, start: np.ndarray, distance: float) -> float:
    """+1 (up) where the guard admits it, else -1 (down): at the top of the reach only down is left.
    Neither: the arm stands outside the reach or below the floor, and nothing moves."""
    from app.hardware.motion_guard import PoseRefused

    why = ""
    for direction in (1.0, -1.0):
        goal = start.copy()
        goal[2, 3] += direction * distance
        try:
            guard.admit(start, goal, guard.max_speed)
            return direction
        except PoseRefused as exc:
            why = str(exc)
    raise UserError(f"no test motion from where the arm stands: {why}; nothing moved")


def _test_gripper(host: str) -> None:
    """Open, close (nothing between the fingers) and open the Robotiq gripper, reading back where the
    fingers stopped and what the gripper says it felt (OBJ: 3 at the position, 2 or 1 stopped on something)."""
    from app.hardware.robotiq import CLOSED, OPEN, RobotiqGripper

    felt = {0: "still moving", 1: "stopped on something (opening)", 2: "stopped on something (closing)",
            3: "at the requested position"}
    hand = RobotiqGripper(host)
    rows = []
    try:
        for name, position in (("open", OPEN), ("close", CLOSED), ("open", OPEN)):
            t0 = time.monotonic()
            obj = hand.move(position)
            rows.append((name, position, hand.position(), felt.get(obj, str(obj)), time.monotonic() - t0))
    finally:
        hand.disconnect()
    table = Table(title=f"Robotiq gripper at {host}")
    for column in ("command", "requested (0-255)", "read back (0-255)", "gripper reports", "took (s)"):
        table.add_column(column, justify="right")
    for name, asked, got, said, took in rows:
        table.add_row(name, str(asked), str(got), said, f"{took:.2f}")
    console.print(table)
    closed = rows[1][2]
    if closed < 200 or rows[1][3] != felt[3]:
        raise UserError(f"the gripper at {host} closed only to {closed} of 255 with nothing between its fingers "
                        f"({rows[1][3]}): check its fingers and the URCap's calibration")
    console.print("gripper ok: opens, closes and reports where its fingers are")


def _line_deviation(trace: list, a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance (mm) of the sampled TCP positions from the commanded straight line a -> b."""
    if not trace:
        return 0.0
    d = (b - a) / max(np.linalg.norm(b - a), 1e-12)
    points = np.array(trace) - a
    off_line = points - np.outer(points @ d, d)
    return 1000 * float(np.max(np.linalg.norm(off_line, axis=1)))


class Fault(str, Enum):
    protective_stop = "protective-stop"
    emergency_stop = "emergency-stop"
    drop_connection = "drop-connection"
    stop_program = "stop-program"


def sim_controller(
    host: str = typer.Option("127.0.0.2", "--host", help="Loopback address to serve on (one per arm)."),
    robotiq: bool = typer.Option(False, "--robotiq", help="Also serve the Robotiq gripper socket (63352)."),
    fault: Optional[Fault] = typer.Option(None, "--fault", help="Inject this fault after --fault-after s."),
    fault_after: float = typer.Option(10.0, "--fault-after", min=0.0, help="Seconds before --fault."),
    duration: Optional[float] = typer.Option(None, "--duration", min=0.1, help="Serve this long, then stop."),
    start_joints: Optional[str] = typer.Option(None, "--start-joints",
                                               help="The joints the emulated arm starts at: six angles in degrees "
                                                    "(\"0,-90,90,-90,-90,0\"), or home for UR's home pose "
                                                    "[default: elbow up, the tool over (0, 0.5, 0.4) m]."),
) -> None:
    """Serve a loopback UR5e controller (RTDE, dashboard, script port) until Ctrl-C."""
    from app.rig.devices import simulated

    q0 = _joints_flag(start_joints, "--start-joints") if start_joints is not None else None
    try:
        emulator = simulated("controller-emulator")(host, robotiq=robotiq, q0=q0)
        emulator.start()
    except (ValueError, OSError) as exc:
        raise UserError(f"cannot serve the UR controller emulator on {host}: {exc}") from None
    ports = f"RTDE {RTDE_PORT}, dashboard {DASHBOARD_PORT}, script {SCRIPT_PORT}" + \
        (f", Robotiq {ROBOTIQ_PORT}" if robotiq else "")
    console.print(f"UR5e controller emulator on {host} ({ports}); Ctrl-C to stop", highlight=False)
    t0 = time.monotonic()
    try:
        while duration is None or time.monotonic() - t0 < duration:
            if fault is not None and time.monotonic() - t0 >= fault_after:
                getattr(emulator, fault.name)()
                console.print(f"injected {fault.value}")
                fault = None
            time.sleep(0.1)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
    console.print("emulator stopped")


def _joints_flag(text: str, flag: str) -> np.ndarray:
    """Six joint angles in degrees, comma-separated, or `home` (UR's home pose), as radians."""
    from app.core.ur5e import UR_HOME_Q_DEG

    if text.strip().lower() == "home":
        return np.radians(UR_HOME_Q_DEG)
    try:
        degrees = [float(v) for v in text.split(",")]
    except ValueError:
        degrees = []
    if len(degrees) != 6 or not all(np.isfinite(degrees)) or any(abs(d) > 360 for d in degrees):
        raise UserError(f"{flag} {text!r}: give six joint angles in degrees between -360 and 360, comma-separated "
                        "(\"0,-90,90,-90,-90,0\"), or home")
    return np.radians(degrees)


from app.cli.hw_cameras import cameras  # noqa: E402 - pyrealsense2 loads only inside the command

hw_app.command("cameras", help="List connected RealSense cameras: serial, firmware, USB type; with --test, "
                              "each one's frame rate and depth fill.")(cameras)
