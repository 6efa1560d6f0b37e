"""The UR controller emulator in a child process, driven from tests and benchmarks.

Why a process: ur-rtde's Python bindings keep the GIL while they block (the receive constructor
waiting for its first package, a synchronous moveL), so an emulator thread in the client's own
interpreter would never run. The child serves the ports; the parent injects faults and reads the
emulated arm's state over a pipe. stop() always ends the child (terminate, then kill).
"""

from __future__ import annotations

import multiprocessing as mp
import time

# What the parent may ask for: fault injection and state; nothing else crosses the pipe.
_ACTIONS = ("protective_stop", "emergency_stop", "release_emergency_stop", "stop_program",
            "drop_connection", "mute_after_greeting", "restore_connection")
START_TIMEOUT_S = 20.0
CALL_TIMEOUT_S = 5.0


def _child(conn, host: str, robotiq: bool, unlock_delay_s: float, q0=None) -> None:
    from sim_fakes.ur_controller import START_Q, URControllerEmulator

    try:
        options = dict(robotiq=robotiq, unlock_delay_s=unlock_delay_s, q0=START_Q if q0 is None else q0)
        if host is None:
            emu = URControllerEmulator.on_free_address(**options)
        else:
            emu = URControllerEmulator(host, **options).start()
    except Exception as exc:  # noqa: BLE001 - reported to the parent as text
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", emu.host))
    try:
        while True:
            if not conn.poll(0.1):
                continue
            action, args = conn.recv()
            if action == "quit":
                break
            if action in _ACTIONS:
                getattr(emu, action)()
                conn.send(("ok", None))
            elif action == "state":
                conn.send(("ok", _state(emu)))
            elif action == "refuse_sessions":
                emu.refuse_sessions = int(args)
                conn.send(("ok", None))
            elif action == "gripper_object":
                emu.gripper.place_object(args)
                conn.send(("ok", None))
            else:
                conn.send(("error", f"unknown action {action!r}"))
    except (EOFError, OSError):
        pass  # the parent is gone
    finally:
        emu.stop()


def _state(emu) -> dict:
    with emu._lock:  # noqa: SLF001 - a consistent picture for the parent
        return {
            "q": emu.q.tolist(),
            "tcp_pose": emu.tcp_pose().tolist(),
            "tcp_offset": emu.T_flange_tcp.tolist(),
            "payload_kg": emu.payload_kg,
            "moving": emu.motion is not None,
            "last_move": emu.last_move,
            "motions": [dict(m) for m in emu.motions],
            "runtime_state": emu.runtime_state,
            "safety_mode": emu.safety_mode,
            "robot_mode": emu.robot_mode,
            "commands": list(emu.commands),
            "watchdog_period": emu.watchdog_period,
            "watchdog_trips": list(emu.watchdog_trips),
            "watchdog_longest_gap": emu.watchdog_longest_gap,
            "dashboard_log": list(emu.dashboard_log),
            "programs": list(emu.programs),
            "gripper_position": None if emu.gripper is None else emu.gripper.position,
            "streams": [dict(stats) for stats in emu.streams],
            "cpu_s": time.process_time(),  # the whole emulator process, every thread
            "wall_s": time.monotonic(),
        }


class EmulatorProcess:
    """`with EmulatorProcess() as robot: connect to robot.host ...`; robot.protective_stop(), robot.state()."""

    def __init__(self, host: str | None = None, robotiq: bool = False, unlock_delay_s: float = 5.0, q0=None):
        """host None: a random free loopback address, read back from .host once started. q0: the joints
        (rad) the emulated arm starts at; None: the emulator's START_Q."""
        self.host = host
        self._args = (host, robotiq, unlock_delay_s, None if q0 is None else [float(v) for v in q0])
        self._proc = None
        self._conn = None

    def start(self) -> "EmulatorProcess":
        ctx = mp.get_context("spawn")  # never fork a process that runs threads
        self._conn, child_end = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(child_end, *self._args), daemon=True)
        self._proc.start()
        child_end.close()
        if not self._conn.poll(START_TIMEOUT_S):
            self.stop()
            raise RuntimeError(f"the UR controller emulator on {self.host} did not start")
        try:
            status, detail = self._conn.recv()
        except EOFError:  # the child died before it could say why (see its stderr)
            status, detail = "error", "the emulator process exited during start-up"
        if status != "ready":
            self.stop()
            raise RuntimeError(f"the UR controller emulator on {self.host or 'loopback'} failed: {detail}")
        self.host = detail
        return self

    def _call(self, action: str, args=None):
        self._conn.send((action, args))
        if not self._conn.poll(CALL_TIMEOUT_S):
            raise RuntimeError(f"the UR controller emulator on {self.host} did not answer {action}")
        status, value = self._conn.recv()
        if status != "ok":
            raise RuntimeError(value)
        return value

    def state(self) -> dict:
        return self._call("state")

    def refuse_sessions(self, n: int) -> None:
        """Cut the next n RTDE sessions at their first recipe, as a controller does right after a stop."""
        self._call("refuse_sessions", n)

    def set_gripper_object(self, position: int | None) -> None:
        """Where closing fingers meet the rope (0..255), or None for an empty grasp."""
        self._call("gripper_object", position)

    # Faults (URControllerEmulator documents what each one does to the emulated arm).
    def protective_stop(self) -> None:
        self._call("protective_stop")

    def emergency_stop(self) -> None:
        self._call("emergency_stop")

    def release_emergency_stop(self) -> None:
        self._call("release_emergency_stop")

    def stop_program(self) -> None:
        self._call("stop_program")

    def drop_connection(self) -> None:
        self._call("drop_connection")

    def mute_after_greeting(self) -> None:
        self._call("mute_after_greeting")

    def restore_connection(self) -> None:
        self._call("restore_connection")

    def stop(self) -> None:
        if self._proc is None:
            return
        try:
            if self._proc.is_alive():
                self._conn.send(("quit", None))
        except (OSError, BrokenPipeError):
            pass
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2.0)
        self._conn.close()
        self._proc = None

    def __enter__(self) -> "EmulatorProcess":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

