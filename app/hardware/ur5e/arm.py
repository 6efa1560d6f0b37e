"""A UR5e arm over ur-rtde: RTDEReceiveInterface, RTDEControlInterface and DashboardClient.

Protocol facts are from docs/hardware.md (checked against ur-rtde 1.6.5) and Universal
Robots' RTDE and Dashboard Server documentation. Every motion goes through Arm.move_linear (the
MotionGuard: workspace box, reach, speed cap) before this adapter sends anything. Moves are sent
asynchronously and watched at 250 Hz, so a protective stop, an emergency stop, a stopped program, a
lost connection, a Ctrl-C or the interface's abort condition each stop the arm and end the move with a
clear error instead of hanging in the client's 300 s wait.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from app.core.errors import UserError
from app.hardware import interfaces
from app.hardware.ur5e import kinematics as ur5e
from app.hardware.interfaces import (Arm, ArmFault, ArmHealth, ConnectionLost, EmergencyStop, ProgramStopped,
                                     ProtectiveStop)
from app.hardware.motion_guard import MotionGuard, PoseRefused
from app.hardware.ur5e.pose import matrix_to_pose, pose_to_matrix

log = logging.getLogger(__name__)

from app.core.ur5e import (DASHBOARD_PORT, ROBOT_MODES, ROBOT_RUNNING, RTDE_PORT, RUNTIME_PLAYING,  # noqa: E402
                           SAFE_TO_MOVE, SAFETY_MODES)

POLL_S = 0.004
KICK_HZ = 50  # the script watchdog's kicks: 25 per period at its 2 Hz, so late ones do not stop the arm


class ControllerUnreachable(UserError):
    """Nothing that speaks UR's protocols answers at the host."""


@dataclass(frozen=True)
class UR5eConfig:
    host: str
    tcp_offset: tuple[float, ...] = (0.0, 0.0, 0.17, 0.0, 0.0, 0.0)  # flange to fingertips, UR pose
    payload_kg: float = 0.925  # a Robotiq 2F-85
    payload_cog: tuple[float, float, float] = (0.0, 0.0, 0.058)
    connect_retries: int = 3  # the RTDE constructor fails right after a protective stop (field pain)
    retry_pause_s: float = 1.0
    probe_timeout_s: float = 1.5  # per port: an unreachable host is reported well within 5 s
    watchdog_s: float = 0.5  # no new RTDE timestamp for this long: the connection is lost
    # The control script's own watchdog (ur-rtde setWatchdog): the controller stops the program, and so
    # the arm, when this client has not written for 1/script_watchdog_hz s: a client that dies without
    # a word (kill -9, a crash, a pulled cable). Kicked at KICK_HZ from a background thread; 0: off.
    script_watchdog_hz: float = 2.0  # within 0.5 s; a tighter one stopped healthy runs on a loaded 2-core machine
    stop_deceleration: float = 2.0  # m/s^2 for stopL
    stop_joint_deceleration: float = 2.0  # rad/s^2 for stopJ, after a joint move
    goal_tolerance_m: float = 0.002  # a move ending further than this from its goal is an error
    protective_unlock_s: float = 5.0  # a controller refuses to unlock sooner (docs/hardware.md, Dashboard)


def probe_controller(host: str, timeout: float = 1.5) -> None:
    """Fail fast, with one clear line, unless RTDE and the dashboard answer at `host`.

    ur-rtde's receive constructor waits without a timeout for its first package while holding the
    GIL, so nothing in Python could interrupt it: prove first, with plain sockets and a timeout on
    every wait, that the host goes through the whole RTDE handshake that constructor needs (protocol
    version, an output recipe, start, a first data package: RTDE guide) and that its dashboard greets
    and answers.
    """
    where = f"the UR controller at {host}"
    try:
        with socket.create_connection((host, RTDE_PORT), timeout=timeout) as s:
            s.settimeout(timeout)
            _rtde_exchange(s, "V", struct.pack(">H", 2), where)
            # The receive constructor goes on to a recipe, a start and the first data package: a
            # controller that greets and then falls silent must be found here, not there. One that
            # cuts the session instead is alive (right after a stop it does: the connect retries).
            try:
                recipe = _rtde_exchange(s, "O", struct.pack(">d", 125.0) + b"timestamp", where)
                if recipe and recipe[0] != 0:
                    _rtde_exchange(s, "S", b"", where)
                    _rtde_read(s, "U", where)
                    s.sendall(struct.pack(">HB", 3, ord("P")))
            except SessionCut:
                pass
        with socket.create_connection((host, DASHBOARD_PORT), timeout=timeout) as s:
            s.settimeout(timeout)
            if not s.recv(256):
                raise ControllerUnreachable(f"{where} closed the dashboard connection (port {DASHBOARD_PORT})")
            s.sendall(b"robotmode\n")  # a dashboard that greets must also answer
            if not s.recv(256):
                raise ControllerUnreachable(f"{where} closed the dashboard connection (port {DASHBOARD_PORT})")
    except socket.gaierror:
        raise ControllerUnreachable(f"cannot resolve the UR controller host {host!r}") from None
    except (TimeoutError, socket.timeout):
        raise ControllerUnreachable(f"{where} did not answer within {timeout:g} s; check the network "
                                    "cable, the robot's IP address and that it is powered") from None
    except OSError as exc:
        raise ControllerUnreachable(f"cannot reach {where}: {exc.strerror or exc}") from None


def _rtde_exchange(s: socket.socket, kind: str, payload: bytes, where: str) -> bytes:
    """Send one RTDE request and return the payload of its reply (RTDE guide: header >HB)."""
    s.sendall(struct.pack(">HB", 3 + len(payload), ord(kind)) + payload)
    return _rtde_read(s, kind, where)


def _rtde_read(s: socket.socket, kind: str, where: str) -> bytes:
    """The next RTDE package, which must be of `kind`; the socket's timeout bounds every wait."""
    header = _read_exactly(s, 3, where)
    size, got = struct.unpack(">HB", header)
    if got != ord(kind) or size < 3:
        raise ControllerUnreachable(f"{where} port {RTDE_PORT} answers, but not with RTDE")
    return _read_exactly(s, size - 3, where)


class SessionCut(ControllerUnreachable):
    """The controller closed the RTDE session: it is there, but refuses a session now."""


def _read_exactly(s: socket.socket, n: int, where: str) -> bytes:
    data = b""
    while len(data) < n:
        try:
            chunk = s.recv(n - len(data))
        except ConnectionResetError:
            chunk = b""
        if not chunk:
            raise SessionCut(f"{where} closed the RTDE connection (port {RTDE_PORT})")
        data += chunk
    return data


def _retry(what: str, host: str, make: Callable, retries: int, pause: float):
    for attempt in range(1, retries + 1):
        try:
            return make()
        except RuntimeError as exc:
            if attempt == retries:
                raise ControllerUnreachable(f"{what} to the UR controller at {host} failed after "
                                            f"{retries} tries: {exc}") from None
            log.warning("%s to %s failed (%s); retrying in %.1f s", what, host, exc, pause)
            time.sleep(pause)


@dataclass(frozen=True)
class URStatus:
    robot_mode: str
    safety_mode: str
    program_running: bool
    q: list[float]
    tcp_pose: list[float]  # x, y, z, rx, ry, rz in the controller's current TCP
    serial: str
    version: str


def read_status(host: str, timeout: float = 1.5) -> URStatus:
    """The controller's modes and joint and TCP state, read-only (no control script uploaded)."""
    import dashboard_client
    import rtde_receive

    probe_controller(host, timeout)
    receive = _retry("connecting RTDE", host, lambda: rtde_receive.RTDEReceiveInterface(host), 3, 1.0)
    dashboard = dashboard_client.DashboardClient(host)
    try:
        dashboard.connect()
        serial, version = _safe(dashboard.getSerialNumber), _safe(dashboard.polyscopeVersion)
        return URStatus(
            robot_mode=ROBOT_MODES.get(receive.getRobotMode(), str(receive.getRobotMode())),
            safety_mode=SAFETY_MODES.get(receive.getSafetyMode(), str(receive.getSafetyMode())),
            program_running=receive.getRuntimeState() == RUNTIME_PLAYING,
            q=list(receive.getActualQ()), tcp_pose=list(receive.getActualTCPPose()),
            serial=serial, version=version)
    finally:
        receive.disconnect()
        dashboard.disconnect()


def _safe(call: Callable[[], str]) -> str:
    try:
        return str(call())
    except RuntimeError:
        return "?"


class UR5eArm(Arm):
    """A connected UR5e. Construct, use, and always close() (or use it as a context manager)."""

    def __init__(self, guard: MotionGuard, config: UR5eConfig):
        super().__init__(guard)
        import dashboard_client
        import rtde_control
        import rtde_receive

        self.config = c = config
        self.host = c.host
        self._control = None
        self._receive = None
        self._dashboard = None
        self._closing = threading.Event()
        # ur-rtde's control client is one socket and one command register: the kicking thread and the
        # commanding one take turns.
        self._control_lock = threading.Lock()
        self._last_stamp, self._last_change = -1.0, time.monotonic()
        self.protective_stop_at: float | None = None
        self._joint_move = False  # a moveJ is under way (stop() then sends stopJ)
        # Called at every poll of a move with (T_base_tcp, q): tracking-error checks record the path;
        # a simulated world can follow the arm (see the report on `deri run --robot ur5e --camera fake`).
        self.on_poll: Callable[[np.ndarray, np.ndarray], None] | None = None
        self.T_flange_tcp = pose_to_matrix(c.tcp_offset)
        probe_controller(c.host, c.probe_timeout_s)
        try:
            self._receive = _retry("connecting RTDE", c.host, lambda: rtde_receive.RTDEReceiveInterface(c.host),
                                   c.connect_retries, c.retry_pause_s)
            self._dashboard = dashboard_client.DashboardClient(c.host)
            self._dashboard.connect()
            self._check_modes("connecting")
            self._control = _retry("starting the control script", c.host,
                                   lambda: rtde_control.RTDEControlInterface(c.host),
                                   c.connect_retries, c.retry_pause_s)
            self._control.setTcp(list(c.tcp_offset))
            self._control.setPayload(c.payload_kg, list(c.payload_cog))
            self._arm_script_watchdog()
        except BaseException:
            self._disconnect()
            raise
        self._watchdog = threading.Thread(target=self._watch, name=f"ur5e-watchdog-{c.host}", daemon=True)
        self._watchdog.start()

    # --- state -------------------------------------------------------------------------------------
    def _watch(self) -> None:
        """Note when the RTDE timestamp last advanced (the dropped-connection watchdog), and kick the
        control script's watchdog while this process lives."""
        while not self._closing.wait(1.0 / KICK_HZ):
            receive = self._receive
            if receive is None:
                return
            self._note(receive.getTimestamp())
            self._kick()

    def _arm_script_watchdog(self) -> None:
        hz = self.config.script_watchdog_hz
        if hz > 0 and not self._control_call(lambda: self._control.setWatchdog(hz)):
            raise ArmFault(f"the UR5e at {self.host} refused to set the control script's watchdog")

    def _kick(self) -> None:
        control = self._control
        if control is None or self.config.script_watchdog_hz <= 0 or not self._control_lock.acquire(timeout=0.05):
            return  # a command holds the client: its own writes count as kicks
        try:
            control.kickWatchdog()
        except RuntimeError as exc:
            log.warning("kicking the script watchdog on %s failed: %s", self.host, exc)
        finally:
            self._control_lock.release()

    def _control_call(self, call: Callable, wait_s: float | None = None):
        """`call` on the control client, in turn with the kicks. `wait_s`: give up (False) rather than
        wait longer for a command that hangs in another thread (a controller silent mid-handshake)."""
        if not self._control_lock.acquire(timeout=-1 if wait_s is None else wait_s):
            log.error("UR5e %s: the control client is still held by a hung command", self.host)
            return False
        try:
            return call()
        finally:
            self._control_lock.release()

    def _note(self, stamp: float) -> None:
        if stamp != self._last_stamp:
            self._last_stamp, self._last_change = stamp, time.monotonic()

    def _send(self, what: str, command: Callable[[], bool]) -> bool:
        """Run a ur-rtde command in a helper thread while this one watches the stream: ur-rtde waits
        for good for a controller that falls silent before acknowledging a command (it releases the
        GIL meanwhile), so a cable pulled at that moment would otherwise hang the run."""
        outcome: list = []

        def run() -> None:
            try:
                outcome.append(command())
            except RuntimeError as exc:
                outcome.append(exc)

        worker = threading.Thread(target=run, name=f"ur5e-{what}-{self.host}", daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(POLL_S)
            if worker.is_alive() and self._connection_lost():
                log.error("UR5e %s fell silent before acknowledging %s; that call is abandoned", self.host, what)
                raise self._lost()
        if isinstance(outcome[0], RuntimeError):
            raise ArmFault(f"the UR5e at {self.host} failed {what}: {outcome[0]}")
        return outcome[0]

    def _connection_lost(self) -> bool:
        if not self._receive.isConnected():
            return True
        self._note(self._receive.getTimestamp())  # between watchdog samples, look directly
        return time.monotonic() - self._last_change > self.config.watchdog_s

    def _lost(self) -> ConnectionLost:
        return ConnectionLost(f"lost the connection to the UR5e at {self.host}: no RTDE data for over "
                              f"{self.config.watchdog_s:g} s; the arm's state is unknown, check it")

    def fault(self) -> ArmFault | None:
        """What keeps the arm from moving now, as the error to raise; None when it may move."""
        h = self.host
        if self._connection_lost():
            return self._lost()
        r = self._receive
        if r.isEmergencyStopped() or r.getSafetyMode() in (6, 7):
            return EmergencyStop(f"emergency stop on the UR5e at {h}: the run ends here; release the "
                                 "emergency stop and power the arm on at the pendant before running again")
        if r.isProtectiveStopped() or r.getSafetyMode() == 3:
            if self.protective_stop_at is None:
                self.protective_stop_at = time.monotonic()
            return ProtectiveStop(f"protective stop on the UR5e at {h}: the step was aborted; inspect the "
                                  "cause, then it can be cleared (not sooner than 5 s after the stop)")
        if r.getSafetyMode() not in SAFE_TO_MOVE:
            mode = SAFETY_MODES.get(r.getSafetyMode(), r.getSafetyMode())
            return ArmFault(f"the UR5e at {h} is in safety mode {mode}: clear it at the pendant")
        if r.getRobotMode() != ROBOT_RUNNING:
            mode = ROBOT_MODES.get(r.getRobotMode(), r.getRobotMode())
            return ArmFault(f"the UR5e at {h} is in robot mode {mode}, not RUNNING: power it on and "
                            "release the brakes at the pendant")
        if self._control is not None and r.getRuntimeState() != RUNTIME_PLAYING:
            return ProgramStopped(f"the control program on the UR5e at {h} stopped (Stop pressed on the "
                                  "pendant?); the arm is at rest")
        return None

    def _check_modes(self, doing: str) -> None:
        why = self.fault()
        if why is not None:
            log.error("UR5e %s while %s: %s", self.host, doing, why)
            raise why

    def tcp_pose(self) -> np.ndarray:
        if self._connection_lost():
            raise self.fault() or self._lost()
        return pose_to_matrix(self._receive.getActualTCPPose())

    def joint_positions(self) -> np.ndarray:
        return np.array(self._receive.getActualQ())

    def health(self) -> ArmHealth:
        why = self.fault()
        return ArmHealth(True) if why is None else ArmHealth(False, str(why))

    # --- motion ------------------------------------------------------------------------------------
    def _move_linear(self, T_base_tcp: np.ndarray, speed: float, acceleration: float) -> None:
        self._check_modes("starting a move")
        p = T_base_tcp[:3, 3]
        if ur5e.inverse(T_base_tcp, self.joint_positions(), self.T_flange_tcp) is None:
            raise PoseRefused(f"refused TCP pose ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m: no joint "
                              "solution for that orientation")
        goal = matrix_to_pose(T_base_tcp)
        should_abort = getattr(self, "_should_abort", lambda: False)  # interfaces.Arm.watching, if present
        if should_abort():
            raise self._aborted()
        try:
            # Asynchronous, so that this loop (not the client's 300 s wait) watches the move.
            if not self._send("moveL", lambda: self._control_call(
                    lambda: self._control.moveL(goal, speed, acceleration, True))):
                raise self.fault() or ArmFault(f"the UR5e at {self.host} refused moveL to {np.round(goal, 4)}")
            self._follow(goal, should_abort)
        except BaseException:
            self.stop()  # every way out of a move stops the arm: faults, Ctrl-C, aborts
            raise

    def move_joints(self, q_goal, speed: float) -> None:
        """Move every joint at once to q_goal (rad; UR's moveJ), the leading joint at `speed` rad/s at
        most; blocks until done. The motion guard admits the move first (where the tool ends, the path's
        reach, the speed caps): this is how a run reaches its ready pose from wherever the arm rests."""
        q_goal = np.asarray(q_goal, dtype=float)
        motion = self.guard.admit_joint_move(self.joint_positions(), q_goal, speed,
                                             lambda q: ur5e.forward(q, self.T_flange_tcp))
        self._check_modes("starting a joint move")
        goal = matrix_to_pose(motion.T_end)
        should_abort = getattr(self, "_should_abort", lambda: False)
        if should_abort():
            raise self._aborted()
        self._joint_move = True  # stopped with stopJ: a joint move brakes in joint space
        try:
            if not self._send("moveJ", lambda: self._control_call(
                    lambda: self._control.moveJ([float(v) for v in q_goal], motion.speed, motion.acceleration,
                                                True))):
                raise self.fault() or ArmFault(f"the UR5e at {self.host} refused moveJ to "
                                               f"{np.round(np.degrees(q_goal), 1).tolist()} deg")
            self._follow(goal, should_abort)
        except BaseException:
            self.stop()  # as for every move: faults, Ctrl-C and aborts stop the arm
            raise
        finally:
            self._joint_move = False

    def _follow(self, goal: list[float], should_abort: Callable[[], bool]) -> None:
        steady, stamp = 0, None
        while steady < 3:  # three quiet polls in a row after the operation ended, each on new data
            time.sleep(POLL_S)
            why = self.fault()
            if why is not None:
                log.error("UR5e %s during a move to %s: %s", self.host, np.round(goal[:3], 4).tolist(), why)
                raise why
            if should_abort():
                raise self._aborted()
            if self.on_poll is not None:
                self.on_poll(pose_to_matrix(self._receive.getActualTCPPose()), self.joint_positions())
            if self._receive.getTimestamp() == stamp:
                continue  # no news: a silent controller is not a finished move (the watchdog decides)
            stamp = self._receive.getTimestamp()
            progress = self._control_call(lambda: self._control.getAsyncOperationProgressEx())
            running = progress.isAsyncOperationRunning()
            still = np.linalg.norm(self._receive.getActualTCPSpeed()[:3]) < 1e-3
            steady = steady + 1 if (not running and still) else 0
        reached = np.linalg.norm(np.subtract(self._receive.getActualTCPPose()[:3], goal[:3]))
        if reached > self.config.goal_tolerance_m:
            raise ArmFault(f"the UR5e at {self.host} stopped {1000 * reached:.1f} mm short of "
                           f"{np.round(goal[:3], 4).tolist()}")

    def _aborted(self) -> Exception:
        aborted = getattr(interfaces, "MotionAborted", ArmFault)
        return aborted("motion stopped: the watch condition came true")

    def stop(self) -> None:
        """stopL when the control script can hear it; a no-op when there is nothing to stop."""
        if self._control is None or self._receive is None:
            return
        try:
            if not self._connection_lost() and self._receive.getRuntimeState() == RUNTIME_PLAYING:
                if self._joint_move:
                    self._control_call(lambda: self._control.stopJ(self.config.stop_joint_deceleration), wait_s=1.0)
                else:
                    self._control_call(lambda: self._control.stopL(self.config.stop_deceleration), wait_s=1.0)
        except RuntimeError as exc:
            log.warning("stopL on %s failed: %s", self.host, exc)

    # --- recovery and shutdown -----------------------------------------------------------------------
    def clear_protective_stop(self, confirm: Callable[[str], bool]) -> bool:
        """After a protective stop: wait out the controller's 5 s, ask the operator, unlock through
        the dashboard and restart the control script. False when the operator declines."""
        if not self._receive.isProtectiveStopped():
            return True
        since = time.monotonic() - (self.protective_stop_at or time.monotonic())
        time.sleep(max(0.0, self.config.protective_unlock_s - since))
        if not confirm(f"Unlock the protective stop on the UR5e at {self.host}? Inspect the cause first."):
            return False
        try:
            self._dashboard.unlockProtectiveStop()
        except RuntimeError as exc:
            raise ProtectiveStop(f"the UR5e at {self.host} refused to unlock its protective stop: {exc}") from None
        deadline = time.monotonic() + 3.0
        while self._receive.isProtectiveStopped() and time.monotonic() < deadline:
            time.sleep(0.02)
        self._restart_script()
        self.protective_stop_at = None
        log.info("UR5e %s: protective stop cleared by the operator", self.host)
        return True

    def _restart_script(self) -> None:
        if not self._control_call(self._control.reuploadScript):
            raise ProgramStopped(f"could not restart the control script on the UR5e at {self.host}")
        deadline = time.monotonic() + 5.0
        while self._receive.getRuntimeState() != RUNTIME_PLAYING:
            if time.monotonic() > deadline:
                raise ProgramStopped(f"the control script on the UR5e at {self.host} did not start again")
            time.sleep(0.02)
        self._arm_script_watchdog()  # a new script starts without one

    def close(self) -> None:
        """Stop the arm, then the script, then disconnect. Safe to call more than once."""
        try:
            self.stop()
            if self._control is not None and not self._connection_lost():
                self._control_call(self._control.stopScript, wait_s=1.0)
        except RuntimeError as exc:
            log.warning("stopping the script on %s failed: %s", self.host, exc)
        finally:
            self._disconnect()

    def _disconnect(self) -> None:
        self._closing.set()
        watchdog = getattr(self, "_watchdog", None)
        if watchdog is not None:
            watchdog.join(timeout=1.0)
        for name in ("_control", "_receive", "_dashboard"):
            client = getattr(self, name)
            if client is not None:
                try:
                    client.disconnect()
                except RuntimeError:
                    pass
                setattr(self, name, None)

    def __enter__(self) -> "UR5eArm":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def open_ur5e(host: str, guard: MotionGuard, **config) -> UR5eArm:
    """A connected UR5e arm for the rig factory: `open_ur5e("127.0.0.2", guard)`."""
    return UR5eArm(guard, UR5eConfig(host=host, **config))


def open_ur5e_agent(host: str, guard: MotionGuard, gripper: bool = True, **config):
    """The arm and its Robotiq 2F-85 (served by the URCap on the same controller) for one agent.

    Returns (UR5eArm, RobotiqGripper | None). If the gripper cannot be reached the arm is closed again,
    so a failed start leaves nothing connected.
    """
    from app.hardware.robotiq import RobotiqGripper

    arm = open_ur5e(host, guard, **config)
    if not gripper:
        return arm, None
    try:
        return arm, RobotiqGripper(host)
    except BaseException:
        arm.close()
        raise
