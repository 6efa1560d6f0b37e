"""A loopback UR e-Series controller that the unmodified ur-rtde client accepts.

It serves RTDE (30004), the dashboard (29999), the script port (30003) and optionally a Robotiq
2F-85 URCap socket (63352) on one loopback address, with a kinematic UR5e behind them. The wire
facts, quirks and command table come from docs/hardware.md (checked against ur-rtde 1.6.5)
and Universal Robots' RTDE and Dashboard Server documentation.

The uploaded control script is not interpreted: the emulator recognises it and runs the command loop
that script would run (registers in, registers out) natively, at 500 Hz. Faults (protective stop,
emergency stop, a dropped connection, the program stopped) are injected from Python.

    with URControllerEmulator("127.0.0.2") as robot:
        rtde_receive.RTDEReceiveInterface("127.0.0.2").getActualTCPPose()

Every thread is a daemon, every loop waits at most 0.1 s between looks at the stop flag, and stop()
joins them all, so a test fixture never leaves a server behind.
"""

from __future__ import annotations

import ipaddress
import logging
import random
import select
import socket
import struct
import threading
import time

import numpy as np

from app.hardware.ur5e import kinematics as ur5e
from app.hardware.ur5e.pose import matrix_to_pose, pose_to_matrix
from sim_fakes.robotiq_emulator import RobotiqEmulator
from sim_fakes.ur_motion import (PathMotion, PlannedMotion, ServoMotion, Unreachable, VelocityMotion,
                                 joint_motion, linear_motion)

log = logging.getLogger(__name__)

from app.core.ur5e import (DASHBOARD_PORT, ROBOT_IDLE, ROBOT_MODES, ROBOT_POWER_OFF, ROBOT_RUNNING,  # noqa: E402
                           ROBOTIQ_PORT, RTDE_PORT, RUNTIME_PLAYING, RUNTIME_STOPPED, SAFETY_MODES, SAFETY_NORMAL,
                           SAFETY_PROTECTIVE_STOP, SAFETY_ROBOT_EMERGENCY_STOP, SCRIPT_PORT)

# Emulator only, never sent to a real URCap: `SET SIM_OBJECT n` tells the emulated gripper that
# closing fingers meet an object at position n (1..255; -1: nothing), as a simulated world sees it.
SIM_OBJECT = "SIM_OBJECT"
CONTROL_HZ = 500  # e-Series controller and RTDE rate (docs/hardware.md: major version > 3 means 500 Hz)
VERSION = (5, 15, 0, 1)  # reported PolyScope version
POLL_S = 0.1  # longest wait before a loop looks at the stop flag again
# Elbow up, tool pointing down, with a 0.17 m gripper TCP near (0, 0.5, 0.4): the fake rig's retreat pose.
START_Q = np.array([-1.841, -1.574, 1.363, -1.360, -1.571, -0.270])

# safety_status_bits: 0 normal, 2 protective stop, 6 robot e-stop, 7 emergency stopped, 10 stopped by safety
SAFETY_BIT_NORMAL, SAFETY_BIT_PROTECTIVE, SAFETY_BIT_ROBOT_ESTOP, SAFETY_BIT_ESTOP = 1, 1 << 2, 1 << 6, 1 << 7
SAFETY_BIT_STOPPED = 1 << 10

# The client decodes data with its own type table and ignores the types we reply (docs/hardware.md),
# so these sizes must match what ur-rtde expects for each field.
STRUCT = {"BOOL": "?", "UINT8": "B", "UINT32": "I", "UINT64": "Q", "INT32": "i", "DOUBLE": "d",
          "VECTOR3D": "3d", "VECTOR6D": "6d", "VECTOR6INT32": "6i", "VECTOR6UINT32": "6I"}
_V6D = ("target_q target_qd target_qdd target_current target_moment actual_q actual_qd actual_qdd "
        "actual_current actual_current_as_torque actual_moment joint_control_output actual_TCP_pose "
        "actual_TCP_speed actual_TCP_force target_TCP_pose target_TCP_speed joint_temperatures "
        "actual_joint_voltage ft_raw_wrench payload_inertia external_force_torque").split()
_V3D = "actual_tool_accelerometer payload_cog elbow_position elbow_velocity".split()
_INT32 = "robot_mode safety_mode safety_status tool_mode tool_output_voltage".split()
_UINT32 = ("runtime_state robot_status_bits safety_status_bits output_bit_registers0_to_31 "
           "output_bit_registers32_to_63 input_bit_registers0_to_31 input_bit_registers32_to_63 "
           "speed_slider_mask").split()
_UINT64 = "actual_digital_input_bits actual_digital_output_bits".split()
_UINT8 = ("standard_digital_output_mask standard_digital_output configurable_digital_output_mask "
          "configurable_digital_output tool_digital_output_mask tool_digital_output "
          "standard_analog_output_mask standard_analog_output_type tool_analog_input_types "
          "analog_io_types").split()


def field_type(name: str) -> str | None:
    """The RTDE type of a field, or None (the controller answers NOT_FOUND)."""
    for kind, names in (("VECTOR6D", _V6D), ("VECTOR3D", _V3D), ("INT32", _INT32), ("UINT32", _UINT32),
                        ("UINT64", _UINT64), ("UINT8", _UINT8)):
        if name in names:
            return kind
    if name == "joint_mode":
        return "VECTOR6INT32"
    for prefix, kind in (("output_int_register_", "INT32"), ("input_int_register_", "INT32"),
                         ("output_double_register_", "DOUBLE"), ("input_double_register_", "DOUBLE"),
                         ("output_bit_register_", "BOOL"), ("input_bit_register_", "BOOL")):
        if name.startswith(prefix) and name[len(prefix):].isdigit() and int(name[len(prefix):]) < 64:
            return kind
    doubles = ("timestamp actual_execution_time speed_scaling target_speed_fraction actual_momentum "
               "actual_main_voltage actual_robot_voltage actual_robot_current standard_analog_input0 "
               "standard_analog_input1 standard_analog_output0 standard_analog_output1 payload "
               "tool_analog_input0 tool_analog_input1 tool_output_current tool_temperature "
               "speed_slider_fraction standard_analog_output_0 standard_analog_output_1 "
               "io_current").split()
    return "DOUBLE" if name in doubles else None


def _zero(kind: str):
    fmt = STRUCT[kind]
    return [0] * int(fmt[0]) if fmt[0].isdigit() else 0


def check_loopback(host: str) -> None:
    """Only loopback addresses: the emulator must never answer on a real network."""
    try:
        ok = ipaddress.ip_address(host).is_loopback
    except ValueError:
        ok = host == "localhost"
    if not ok:
        raise ValueError(f"the UR controller emulator serves loopback addresses only, not {host!r}")


class URControllerEmulator:
    """One emulated UR5e controller on a loopback address. Use start()/stop() or a `with` block."""

    def __init__(self, host: str = "127.0.0.2", robotiq: bool = False, q0=START_Q,
                 unlock_delay_s: float = 5.0, serial: str = "20235500001"):
        check_loopback(host)
        self.host = host
        self.unlock_delay_s = unlock_delay_s  # a real controller refuses to unlock sooner (docs/hardware.md)
        self.serial = serial
        self.gripper = RobotiqEmulator() if robotiq else None
        self._lock = threading.RLock()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._servers: list[socket.socket] = []
        self._clients: set[socket.socket] = set()
        self._silent = False  # dropped connection: nothing in or out
        self._mute = False  # greets (RTDE version, dashboard banner), then answers nothing
        # The control script's RTDE watchdog (ur-rtde's setWatchdog): the program stops when the
        # client's watched input register has not been written for longer than the period.
        self.watchdog_period: float | None = None
        self.watchdog_written = 0.0
        self.watchdog_trips: list[float] = []  # when it stopped the program (time.monotonic())
        self.watchdog_longest_gap = 0.0  # the longest the client went without writing, while watched
        self.refuse_sessions = 0  # RTDE sessions still to cut at their first recipe (as right after a stop)
        # Robot state.
        self.q = np.array(q0, dtype=float)
        self.qd = np.zeros(6)
        self.T_flange_tcp = np.eye(4)
        self.payload_kg, self.payload_cog = 0.0, [0.0, 0.0, 0.0]
        self.robot_mode, self.safety_mode = ROBOT_RUNNING, SAFETY_NORMAL
        self.runtime_state = RUNTIME_STOPPED
        self.protective_stop_at: float | None = None
        self.motion = None
        self.motion_async = False
        self.motion_count = 0  # moves started: the async operation id
        self.last_move: dict | None = None  # what the last moveL/moveJ asked for, for tests
        # Every stretch the arm moved: start, first stop command, end (time.monotonic()), for the audits.
        self.motions: list[dict] = []
        # Control-script registers (docs/hardware.md, "Handshake per command").
        self.reg_base = 0  # 24 with the client's UPPER_RANGE_REGISTERS flag
        self.in_int = [0] * 64
        self.in_dbl = [0.0] * 64
        self.out_int = [0] * 64
        self.out_dbl = [0.0] * 64
        self.busy_cmd = 0  # the synchronous command whose motion is running
        self.commands: list[int] = []  # every command id the script ran, for tests
        self.programs: list[str] = []  # names of uploaded programs
        self.dashboard_log: list[str] = []
        self.streams: list[dict] = []  # per output recipe: fields and packages sent (benchmarks)
        self._t0 = time.monotonic()
        self._snapshot: dict = {}
        self._take_snapshot(0.0)

    # --- lifecycle -------------------------------------------------------------------------------
    def start(self) -> "URControllerEmulator":
        ports = [(RTDE_PORT, self._serve_rtde), (DASHBOARD_PORT, self._serve_dashboard),
                 (SCRIPT_PORT, self._serve_script)]
        if self.gripper is not None:
            ports.append((ROBOTIQ_PORT, self._serve_robotiq))
        try:
            for port, handler in ports:
                server = socket.create_server((self.host, port), reuse_port=False)
                server.settimeout(POLL_S)
                self._servers.append(server)
                self._spawn(self._accept_loop, server, handler, name=f"ur-emu-{port}")
        except OSError:
            self.stop()
            raise
        self._spawn(self._control_loop, name="ur-emu-control")
        return self

    @classmethod
    def on_free_address(cls, tries: int = 50, **kwargs) -> "URControllerEmulator":
        """Started on a random free loopback address (127.1-254.x.y), so that several test runs on one
        machine never collide on the fixed UR ports."""
        rng = random.Random()
        for _ in range(tries):
            host = f"127.{rng.randint(1, 254)}.{rng.randint(0, 255)}.{rng.randint(1, 254)}"
            try:
                return cls(host, **kwargs).start()
            except OSError:
                continue
        raise OSError(f"no free loopback address for the UR controller emulator after {tries} tries")

    def stop(self) -> None:
        self._stopping.set()
        for s in self._servers:
            s.close()
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            _close(c)
        for t in self._threads:
            t.join(timeout=2.0)
        self._threads.clear()
        self._servers.clear()

    def __enter__(self) -> "URControllerEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _spawn(self, target, *args, name: str) -> None:
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # --- faults, injected from Python -------------------------------------------------------------
    def protective_stop(self) -> None:
        """As if the arm hit something: it halts, the program stops, safety says PROTECTIVE_STOP."""
        with self._lock:
            self._halt()
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.protective_stop_at = time.monotonic()
            self.runtime_state = RUNTIME_STOPPED

    def emergency_stop(self) -> None:
        """The red button: the arm halts, powers off, the program stops."""
        with self._lock:
            self._halt()
            self.safety_mode = SAFETY_ROBOT_EMERGENCY_STOP
            self.robot_mode = ROBOT_POWER_OFF
            self.runtime_state = RUNTIME_STOPPED

    def release_emergency_stop(self) -> None:
        """The button pulled up again: safety normal, the arm still powered off (power on, brake release)."""
        with self._lock:
            self.safety_mode = SAFETY_NORMAL

    def stop_program(self) -> None:
        """As if someone pressed Stop on the teach pendant."""
        with self._lock:
            self._halt()
            self.runtime_state = RUNTIME_STOPPED

    def drop_connection(self) -> None:
        """A pulled network cable: nothing is sent or answered any more; the arm halts (as UR's
        RTDE watchdog would stop a program that no longer gets commands)."""
        with self._lock:
            self._silent = True
            self._halt()

    def mute_after_greeting(self) -> None:
        """A controller that answers the RTDE version request and greets on the dashboard, then falls
        silent: a hung controller, or another service on its ports."""
        with self._lock:
            self._mute = True

    def restore_connection(self) -> None:
        with self._lock:
            self._silent = False
            self._mute = False
            clients = list(self._clients)
        for c in clients:  # the old TCP sessions are gone; clients must reconnect
            _close(c)

    def tcp_pose(self) -> np.ndarray:
        with self._lock:
            return ur5e.forward(self.q, self.T_flange_tcp)

    def is_moving(self) -> bool:
        with self._lock:
            return self.motion is not None

    def _halt(self) -> None:
        self.motion = None
        self.qd = np.zeros(6)
        if self.busy_cmd:
            self.busy_cmd = 0
            self.out_int[self.reg_base] = 0  # the command never completes

    def _check_watchdog(self) -> None:
        """rtde_set_watchdog(..., "stop") as the control script sets it: a client that died without a
        word (kill -9, a crash, a pulled cable) stops writing, and the program stops the arm."""
        if self.watchdog_period is None or self.runtime_state != RUNTIME_PLAYING:
            return
        now = time.monotonic()
        if now - self.watchdog_written > self.watchdog_period:
            log.warning("emulator %s: RTDE watchdog: no input for %.3f s, the program stops", self.host,
                        now - self.watchdog_written)
            self.watchdog_trips.append(now)
            self.watchdog_period = None
            self._halt()
            self.runtime_state = RUNTIME_STOPPED

    # --- the controller's 500 Hz loop ------------------------------------------------------------
    def _control_loop(self) -> None:
        dt = 1.0 / CONTROL_HZ
        next_t = time.monotonic()
        while not self._stopping.is_set():
            next_t += dt
            with self._lock:
                self._tick(dt)
                self._check_watchdog()
                self._run_script_step()
                self._note_motion()
                self._take_snapshot(time.monotonic() - self._t0)
            if self.gripper is not None:
                self.gripper.step(dt)
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # fell far behind (a stalled machine): do not try to catch up
                next_t = time.monotonic()

    def _note_motion(self) -> None:
        moving = self.motion is not None
        if moving == bool(self.motions and self.motions[-1]["end"] is None):
            return
        if moving:
            self.motions.append({"start": time.monotonic(), "stop_commanded": None, "end": None})
        else:
            self.motions[-1]["end"] = time.monotonic()

    def _tick(self, dt: float) -> None:
        if self.motion is None:
            self.qd = np.zeros(6)
            return
        q_new = self.motion.step(dt, self.q)
        self.qd = (q_new - self.q) / dt
        self.q = q_new
        if self.motion.done:
            self.motion = None
            self.qd = np.zeros(6)
            if self.busy_cmd:  # a synchronous move finished: tell the client
                self.busy_cmd = 0
                self.out_int[self.reg_base] = 2

    def _take_snapshot(self, now: float) -> None:
        T = ur5e.forward(self.q, self.T_flange_tcp)
        pose = matrix_to_pose(T)
        moving = self.motion is not None
        safety_bits = {SAFETY_NORMAL: SAFETY_BIT_NORMAL,
                       SAFETY_PROTECTIVE_STOP: SAFETY_BIT_PROTECTIVE | SAFETY_BIT_STOPPED,
                       SAFETY_ROBOT_EMERGENCY_STOP: SAFETY_BIT_ROBOT_ESTOP | SAFETY_BIT_ESTOP | SAFETY_BIT_STOPPED,
                       }[self.safety_mode]
        powered = self.robot_mode >= 4
        robot_bits = int(powered) | (int(self.runtime_state == RUNTIME_PLAYING) << 1)
        q, qd = self.q.tolist(), self.qd.tolist()
        tcp_speed = [0.0] * 6 if not moving else self._tcp_speed()
        self._snapshot = {
            "timestamp": now, "target_q": q, "actual_q": q, "target_qd": qd, "actual_qd": qd,
            "actual_TCP_pose": pose, "target_TCP_pose": pose, "actual_TCP_speed": tcp_speed,
            "target_TCP_speed": tcp_speed, "robot_mode": self.robot_mode, "safety_mode": self.safety_mode,
            "safety_status": self.safety_mode, "safety_status_bits": safety_bits,
            "robot_status_bits": robot_bits, "runtime_state": self.runtime_state,
            "joint_mode": [253 if powered else 236] * 6,  # 253 RUNNING, 236 POWER_OFF (UR's joint modes)
            "joint_temperatures": [30.0] * 6, "speed_scaling": 1.0, "target_speed_fraction": 1.0,
            "actual_main_voltage": 48.0, "actual_robot_voltage": 48.0 if powered else 0.0,
            "actual_joint_voltage": [48.0 if powered else 0.0] * 6,
            "actual_tool_accelerometer": [0.0, 0.0, 9.81], "payload": self.payload_kg,
            "payload_cog": list(self.payload_cog), "actual_execution_time": 0.2,
            "output_int": list(self.out_int), "output_double": list(self.out_dbl),
        }

    def _tcp_speed(self) -> list[float]:
        J = ur5e._jacobian(self.q, self.T_flange_tcp)  # noqa: SLF001
        return (J @ self.qd).tolist()

    # --- the control script's command loop (run natively; docs/hardware.md command table) ----------
    def _run_script_step(self) -> None:
        if self.runtime_state != RUNTIME_PLAYING:
            return
        b = self.reg_base
        cmd, state = self.in_int[b], self.out_int[b]
        if state == 0 and not self.busy_cmd and cmd == 0:
            self.out_int[b] = 1  # ready for a command
        elif state == 2 and cmd == 0:
            self.out_int[b] = 1
        elif state == 1 and cmd != 0:
            self._execute(cmd)

    def _d(self, i: int, n: int = 6) -> np.ndarray:
        b = self.reg_base
        return np.array(self.in_dbl[b + i:b + i + n], dtype=float)

    def _i(self, i: int) -> int:
        return self.in_int[self.reg_base + i]

    def _result(self, values=None, flag: int | None = None) -> None:
        b = self.reg_base
        if values is not None:
            self.out_dbl[b:b + 6] = [float(v) for v in values]
        if flag is not None:
            self.out_int[b + 1] = flag

    def _execute(self, cmd: int) -> None:
        b = self.reg_base
        realtime = cmd in (9, 10, 11, 24)  # speedJ, speedL, servoJ, servoL: fire and forget
        if not realtime or not self.commands or self.commands[-1] != cmd:
            self.commands.append(cmd)
        done = True
        try:
            if cmd in (1, 2, 3, 4):  # moveJ, moveJ_IK, moveL, moveL_FK
                done = self._start_move(cmd)
            elif cmd in (33, 34, 15, 16):  # stopL, stopJ, speedStop, servoStop
                if self.motion is not None:
                    if self.motions and self.motions[-1]["stop_commanded"] is None:
                        self.motions[-1]["stop_commanded"] = time.monotonic()
                    self.motion.stop(max(self._d(0, 1)[0], 0.1))
                    done = cmd in (33, 34) and bool(self._i(1))  # async stop returns at once
                    self.busy_cmd = 0 if done else cmd
            elif cmd in (9, 10):
                v, acc, dur = self._d(0), self._d(6, 1)[0], self._d(7, 1)[0]
                if isinstance(self.motion, VelocityMotion):
                    self.motion.retarget(v, acc, dur)
                else:
                    self.motion = VelocityMotion(v, acc, dur, cmd == 10, self.T_flange_tcp)
            elif cmd in (11, 24):
                target = self._d(0)
                if cmd == 24:
                    target = ur5e.inverse(pose_to_matrix(target), self.q, self.T_flange_tcp)
                if target is not None:
                    if isinstance(self.motion, ServoMotion):
                        self.motion.target = target
                    else:
                        self.motion = ServoMotion(target)
            elif cmd in (46, 30):  # getInverseKinematics (30: with qnear)
                seed = self._d(6) if cmd == 30 else self.q
                q = ur5e.inverse(pose_to_matrix(self._d(0)), seed, self.T_flange_tcp)
                self._result(q if q is not None else self.q, flag=int(q is not None))
            elif cmd == 40:  # getTCPOffset
                self._result(matrix_to_pose(self.T_flange_tcp))
            elif cmd == 43:  # getForwardKinematics of the current joints and TCP
                self._result(matrix_to_pose(ur5e.forward(self.q, self.T_flange_tcp)))
            elif cmd == 44:  # getForwardKinematics(q, tcp_offset)
                self._result(matrix_to_pose(ur5e.forward(self._d(0), pose_to_matrix(self._d(6)))))
            elif cmd == 29:  # setTcp
                self.T_flange_tcp = pose_to_matrix(self._d(0))
            elif cmd == 39:  # poseTrans
                self._result(matrix_to_pose(pose_to_matrix(self._d(0)) @ pose_to_matrix(self._d(6))))
            elif cmd == 17:  # setPayload: mass, centre of gravity
                self.payload_kg, self.payload_cog = float(self._d(0, 1)[0]), self._d(1, 3).tolist()
            elif cmd == 47:  # isSteady
                self._result(flag=int(self.motion is None))
            elif cmd == 35:  # setWatchdog: the minimum frequency in input_double_register_0 (ur-rtde 1.6.5's wire)
                frequency = float(self._d(0, 1)[0])
                self.watchdog_period = 1.0 / frequency if frequency > 0 else None
                self.watchdog_written = time.monotonic()
            elif cmd == 255:  # stopScript
                self.watchdog_period = None
                self._halt()
                self.runtime_state = RUNTIME_STOPPED
                self.out_int[b] = 0
                return
            else:
                log.info("emulator %s: command %d acknowledged without effect", self.host, cmd)
        except Unreachable as exc:
            log.warning("emulator %s: %s", self.host, exc)
        if realtime:
            return  # the script stays ready for the next streamed target
        self.out_int[b] = 2 if done else 0

    def _start_move(self, cmd: int) -> bool:
        target = self._d(0)
        speed, acc, asynchronous = self._d(6, 1)[0], self._d(7, 1)[0], bool(self._i(1))
        if cmd == 2:  # moveJ_IK: the pose to joints first
            q = ur5e.inverse(pose_to_matrix(target), self.q, self.T_flange_tcp)
            if q is None:
                raise Unreachable(f"moveJ_IK: no joint solution for {np.round(target, 4).tolist()}")
            target, cmd = q, 1
        if cmd == 4:  # moveL_FK: joints to a pose first
            target, cmd = np.array(matrix_to_pose(ur5e.forward(target, self.T_flange_tcp))), 3
        if cmd == 1:
            self.motion = joint_motion(self.q, target, speed, acc)
        else:
            q0, goal, tcp = self.q.copy(), pose_to_matrix(target), self.T_flange_tcp.copy()
            self.motion = PlannedMotion(lambda: linear_motion(q0, goal, speed, acc, tcp), f"emulator {self.host}")
        self.motion_count += 1
        self.motion_async = asynchronous
        self.last_move = {"cmd": cmd, "speed": float(speed), "acceleration": float(acc)}
        if asynchronous:
            return True
        self.busy_cmd = cmd
        return False

    def _async_progress(self) -> int:
        """output_int_register_2: bits 24-30 op id, bit 15 running, bits 0-14 progress."""
        op = (self.motion_count & 0x7F) << 24
        if isinstance(self.motion, (PathMotion, PlannedMotion)) and self.motion_async:
            return op | (1 << 15) | int(self.motion.progress() * 0x7FFF)
        return op

    # --- RTDE (30004) ------------------------------------------------------------------------------
    def _accept_loop(self, server: socket.socket, handler) -> None:
        while not self._stopping.is_set():
            try:
                conn, _ = server.accept()
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            if self._silent:  # a dropped link answers nothing
                _close(conn)
                continue
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._clients.add(conn)
            self._spawn(self._run_client, conn, handler, name=f"{threading.current_thread().name}-client")

    def _run_client(self, conn: socket.socket, handler) -> None:
        try:
            handler(conn)
        except OSError:
            pass  # the client went away
        finally:
            with self._lock:
                self._clients.discard(conn)
            _close(conn)

    def _serve_rtde(self, conn: socket.socket) -> None:
        buf = bytearray()
        outputs: list[dict] = []  # {"id", "names", "fmt", "period", "next"}
        inputs: dict[int, tuple[list[str], struct.Struct]] = {}
        streaming = False
        while not self._stopping.is_set():
            now = time.monotonic()
            wait = POLL_S
            if streaming and outputs:
                wait = max(0.0, min(min(o["next"] for o in outputs) - now, POLL_S))
            readable, _, _ = select.select([conn], [], [], wait)
            if readable:
                data = conn.recv(65536)
                if not data:
                    return
                if self._silent:
                    continue
                buf += data
                while len(buf) >= 3:
                    size, kind = struct.unpack_from(">HB", buf)
                    if size < 3 or len(buf) < size:
                        break
                    payload = bytes(buf[3:size])
                    del buf[:size]
                    reply = self._rtde_request(kind, payload, outputs, inputs)
                    if kind == ord("S"):
                        streaming = True
                        for o in outputs:
                            o["next"] = time.monotonic()
                    elif kind == ord("P"):
                        streaming = False
                    if reply is not None:
                        conn.sendall(struct.pack(">HB", 3 + len(reply), kind) + reply)
            if streaming and not self._silent and not self._mute:
                now = time.monotonic()
                for o in outputs:
                    if now >= o["next"]:
                        conn.sendall(self._data_package(o))
                        o["stats"]["sent"] += 1
                        o["next"] += o["period"]
                        if o["next"] < now - 0.1:  # stalled: resume the rhythm, do not burst
                            o["next"] = now + o["period"]

    def _rtde_request(self, kind: int, payload: bytes, outputs: list, inputs: dict) -> bytes | None:
        c = chr(kind)
        if c == "V":  # request protocol version: accept 2
            return b"\x01"
        if self._mute:
            return None
        if c == "v":  # URControl version
            return struct.pack(">IIII", *VERSION)
        if c == "O" and self.refuse_sessions > 0:
            # Field pain: the RTDE constructor fails right after a protective stop (docs/hardware.md).
            self.refuse_sessions -= 1
            raise ConnectionAbortedError("session refused")
        if c == "O":  # output recipe: frequency + names
            (freq,) = struct.unpack_from(">d", payload)
            names = [n for n in payload[8:].decode().split(",") if n]
            types = [field_type(n) or "NOT_FOUND" for n in names]
            rid = len(outputs) + 1
            if "NOT_FOUND" not in types:
                fmt = struct.Struct(">B" + "".join(STRUCT[t] for t in types))
                period = 1.0 / min(freq if freq > 0 else CONTROL_HZ, CONTROL_HZ)
                outputs.append({"id": rid, "names": names, "types": types, "fmt": fmt, "period": period,
                                "next": time.monotonic(), "stats": {"fields": len(names), "sent": 0}})
                self.streams.append(outputs[-1]["stats"])
            else:
                rid = 0
            return bytes([rid]) + ",".join(types).encode()
        if c == "I":  # input recipe; the client assumes ids 1..N in setup order (docs/hardware.md)
            names = [n for n in payload.decode().split(",") if n]
            types = [field_type(n) or "NOT_FOUND" for n in names]
            rid = len(inputs) + 1
            if "NOT_FOUND" not in types:
                inputs[rid] = (names, struct.Struct(">" + "".join(STRUCT[t] for t in types)))
                if rid == 1 and names and names[0] == "input_int_register_24":
                    self.reg_base = 24  # the client's UPPER_RANGE_REGISTERS flag
            return bytes([rid]) + ",".join(types).encode()
        if c in "SP":
            return b"\x01"
        if c == "U":
            self._rtde_inputs(payload, inputs)
            return None
        if c == "M":  # a text message from the client: nothing to answer
            return None
        log.info("emulator %s: unknown RTDE package %r", self.host, c)
        return None

    def _rtde_inputs(self, payload: bytes, inputs: dict) -> None:
        recipe = inputs.get(payload[0])
        if recipe is None:
            return
        names, fmt = recipe
        values = fmt.unpack_from(payload, 1)
        if f"input_int_register_{self.reg_base}" in names:  # kickWatchdog writes it, as every command does
            now = time.monotonic()
            if self.watchdog_period is not None:
                self.watchdog_longest_gap = max(self.watchdog_longest_gap, now - self.watchdog_written)
            self.watchdog_written = now
        with self._lock:
            for name, value in zip(names, values):
                index = name.rsplit("_", 1)[-1]
                if name.startswith("input_int_register_"):
                    self.in_int[int(index)] = value
                elif name.startswith("input_double_register_"):
                    self.in_dbl[int(index)] = value

    def _data_package(self, recipe: dict) -> bytes:
        snap = self._snapshot  # replaced whole by the control loop: no lock needed to read it
        values: list = [recipe["id"]]
        for name, kind in zip(recipe["names"], recipe["types"]):
            if name.startswith("output_int_register_"):
                v = snap["output_int"][int(name[20:])]
                if int(name[20:]) == self.reg_base + 2:
                    v = self._async_progress()
            elif name.startswith("output_double_register_"):
                v = snap["output_double"][int(name[23:])]
            else:
                v = snap.get(name)
                if v is None:
                    v = _zero(kind)
            if isinstance(v, list):
                values.extend(v)
            else:
                values.append(v)
        body = recipe["fmt"].pack(*values)
        return struct.pack(">HB", 3 + len(body), ord("U")) + body

    # --- dashboard (29999) -------------------------------------------------------------------------
    def _serve_dashboard(self, conn: socket.socket) -> None:
        conn.sendall(b"Connected: Universal Robots Dashboard Server\n")  # the client reads this first
        for line in _lines(conn, self._stopping):
            if self._silent or self._mute:
                continue
            reply = self._dashboard(line.strip())
            if reply is None:
                return
            conn.sendall(reply.encode() + b"\n")

    def _dashboard(self, command: str) -> str | None:
        """One reply line per command, worded as UR's Dashboard Server does (docs/hardware.md)."""
        self.dashboard_log.append(command)
        c = command.lower()
        with self._lock:
            if c == "polyscopeversion":
                return "URSoftware {}.{}.{}.{} (Dec 12 2026)".format(*VERSION)
            if c == "get serial number":
                return self.serial
            if c == "get robot model":
                return "UR5"
            if c == "is in remote control":
                return "true"
            if c == "robotmode":
                return f"Robotmode: {ROBOT_MODES.get(self.robot_mode, 'RUNNING')}"
            if c == "safetymode":
                return f"Safetymode: {SAFETY_MODES[self.safety_mode]}"
            if c == "safetystatus":
                return f"Safetystatus: {SAFETY_MODES[self.safety_mode]}"
            if c == "programstate":
                playing = self.runtime_state == RUNTIME_PLAYING
                return "PLAYING rtde_control" if playing else "STOPPED <unnamed>"
            if c == "running":
                return f"Program running: {str(self.runtime_state == RUNTIME_PLAYING).lower()}"
            if c == "isprogramsaved":
                return "True rtde_control"
            if c == "stop":
                self._halt()
                self.runtime_state = RUNTIME_STOPPED
                return "Stopped"
            if c == "play":
                if self.safety_mode != SAFETY_NORMAL or self.robot_mode != ROBOT_RUNNING:
                    return "Failed to execute: play"
                self.runtime_state = RUNTIME_PLAYING
                return "Starting program"
            if c == "pause":
                self._halt()
                return "Pausing program"
            if c == "unlock protective stop":
                if self.safety_mode != SAFETY_PROTECTIVE_STOP:
                    return "Protective stop releasing"
                if time.monotonic() - (self.protective_stop_at or 0.0) < self.unlock_delay_s:
                    return "Cannot unlock protective stop until 5s after occurrence. Always inspect " \
                           "cause of protective stop before unlocking"
                self.safety_mode = SAFETY_NORMAL
                return "Protective stop releasing"
            if c == "power on":
                if self.safety_mode == SAFETY_NORMAL and self.robot_mode == ROBOT_POWER_OFF:
                    self.robot_mode = ROBOT_IDLE
                return "Powering on"
            if c == "power off":
                self._halt()
                self.robot_mode, self.runtime_state = ROBOT_POWER_OFF, RUNTIME_STOPPED
                return "Powering off"
            if c == "brake release":
                if self.robot_mode == ROBOT_IDLE:
                    self.robot_mode = ROBOT_RUNNING
                return "Brake releasing"
            if c == "close safety popup":
                return "closing safety popup"
            if c == "close popup":
                return "closing popup"
            if c == "restart safety":
                if self.safety_mode == SAFETY_PROTECTIVE_STOP:
                    self.safety_mode = SAFETY_NORMAL
                    self.robot_mode = ROBOT_POWER_OFF
                return "Restarting safety"
            if c.startswith("load "):
                return f"Loading program: {command[5:]}"
            if c == "quit":
                return None
            return f"could not understand: '{command}'"

    # --- script port (30003) -----------------------------------------------------------------------
    def _serve_script(self, conn: socket.socket) -> None:
        """Raw URScript, no framing, no reply (docs/hardware.md). A program is complete when the
        sender goes quiet for a moment or closes the socket."""
        buf = bytearray()
        while not self._stopping.is_set():
            readable, _, _ = select.select([conn], [], [], 0.02 if buf else POLL_S)
            data = conn.recv(1 << 16) if readable else b""
            if readable and not data:
                self._program(buf.decode(errors="replace"))
                return
            if data:
                buf += data
            elif buf:
                self._program(buf.decode(errors="replace"))
                buf.clear()

    def _program(self, text: str) -> None:
        if self._silent or not text.strip():
            return
        first = text.lstrip().splitlines()[0]
        name = first[4:].split("(")[0] if first.startswith("def ") else "<script line>"
        self.programs.append(name)
        with self._lock:
            if name != "rtde_control":
                log.info("emulator %s: program %r received, not run", self.host, name)
                return
            if self.safety_mode != SAFETY_NORMAL or self.robot_mode != ROBOT_RUNNING:
                log.warning("emulator %s: control script refused (safety %d, robot mode %d)",
                            self.host, self.safety_mode, self.robot_mode)
                return
            self._halt()
            self.out_int[self.reg_base] = 0
            self.runtime_state = RUNTIME_PLAYING

    # --- Robotiq URCap socket (63352) -------------------------------------------------------------
    def _serve_robotiq(self, conn: socket.socket) -> None:
        for line in _lines(conn, self._stopping):
            if self._silent:
                continue
            words = line.split()
            if len(words) == 3 and words[:2] == ["SET", SIM_OBJECT] and words[2].lstrip("-").isdigit():
                position = int(words[2])
                self.gripper.place_object(position if 0 < position <= 255 else None)
                conn.sendall(b"ack")
                continue
            conn.sendall(self.gripper.handle(line.strip()).encode())


def _lines(conn: socket.socket, stopping: threading.Event):
    """Text lines from a socket until it closes or the emulator stops."""
    buf = b""
    while not stopping.is_set():
        readable, _, _ = select.select([conn], [], [], POLL_S)
        if not readable:
            continue
        data = conn.recv(4096)
        if not data:
            return
        buf += data
        while b"\n" in buf:
            line, buf = buf.split(b"\n", 1)
            yield line.decode(errors="replace")


def _close(s: socket.socket) -> None:
    try:
        s.shutdown(socket.SHUT_RDWR)
    except OSError:
        pass
    s.close()
