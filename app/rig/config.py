"""The rig config file (TOML, read with the standard library's tomllib): the agents of a hardware rig
and overrides of the run's settings. configs/rig.example.toml shows every key.

    robot = "ur5e"
    camera = "d455"               # or "fake": the simulated camera on a MuJoCo world following the arms
    target_xy = [0.6, 0.0]        # where the box should go, world frame (m); real cameras only
    ready_joints_deg = [-105.5, -90.2, 78.1, -77.9, -90.0, -15.5]  # every arm's ready pose (optional)
    [settings]                    # any field of app/core/settings.py Settings
    max_steps = 12
    [settings.workspace]          # any field of app/core/workspace.py Workspace
    box_max = [0.85, 0.85, 0.40]
    [[agents]]                    # one table per arm
    host = "192.168.1.10"
    camera_serial = "215122251234"
    calibration = "calib/left.json"   # relative to this file (`deri calibrate` writes it)
    rope_length_m = 3.0           # its rope, from the box to the free end (optional)
    ready_joints_deg = [...]      # this arm's ready pose, six joint angles in degrees (optional)
    [agents.limits]               # this arm's own caps: max_speed, max_acceleration, workspace
    max_speed = 0.25

Every key is checked on load: an unknown or mistyped key, a value of the wrong type, or one that no
rig may ask for (a speed or acceleration above the UR5e's, a workspace beyond its reach or below the
floor, an inverted box, a stop distance beyond the success distance) is one line naming the file, the
key, the value and the bound; the bounds are those of app/core/settings.py, workspace.py and
app/rig/rig.py (AgentSpec), which check every instance. The file itself is read bounded
(app.core.files: at most 1 MiB, nested at most 32 deep). On a calibrated rig the workspace keys may
only tighten each agent's calibrated workspace (app.rig.devices). Command-line flags override the
file (--robot, --camera, --host, --serial, --record, --replay).
"""

from __future__ import annotations

import ipaddress
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Callable


import numpy as np

from app.core import checks
from app.core.errors import InvalidValue, UserError, one_line, shown
from app.core.files import SMALL_FILE_BYTES, load_toml
from app.rig.rig import AgentSpec, RigRequest, never_confirms
from app.core.settings import Settings
from app.core.ur5e import READY_Q_DEG
from app.core.workspace import Workspace
from app.hardware.ur5e import kinematics as ur5e
from app.hardware.ur5e.arm import UR5eConfig
from app.hardware.ur5e.pose import pose_to_matrix

ROBOTS = ("ur5e",)
CAMERAS = ("d455", "fake")
TOP_KEYS = ("robot", "camera", "target_xy", "ready_joints_deg", "settings", "agents")
AGENT_KEYS = ("name", "host", "camera_serial", "calibration", "record", "replay", "rope_length_m",
              "ready_joints_deg", "limits")
LIMIT_KEYS = ("max_speed", "max_acceleration", "workspace")


@dataclass(frozen=True)
class RigConfig:
    path: Path
    robot: str | None
    camera: str | None
    target_xy: tuple[float, float] | None
    settings: Settings
    agents: tuple[AgentSpec, ...]
    # Per agent, the joints (rad) of its ready pose: where every run on the rig first brings it by a
    # joint move (app/control/operator.py); the file's ready_joints_deg, else the UR5e's READY_Q_DEG.
    ready_q: tuple[tuple[float, ...], ...] = ()


class _Where:
    """Names the file and the key in every error."""

    def __init__(self, path: Path):
        self.path = path

    def error(self, key: str, what: str) -> UserError:
        return UserError(one_line(f"{self.path}: {key}: {what}"))

    def where(self, key: str) -> str:
        return one_line(f"{self.path}: {key}")

    def unknown(self, table: dict, known, prefix: str) -> None:
        for key in table:
            if key not in known:
                name = f"{prefix}.{key}" if prefix else key
                raise self.error(name, f"unknown key (known here: {', '.join(known)})")


def load_rig_config(path: str | Path) -> RigConfig:
    path = Path(path)
    where = _Where(path)
    if not path.exists() and not path.is_symlink():
        raise UserError(one_line(f"--config {path}: no such file"))
    raw = load_toml(path, SMALL_FILE_BYTES)
    where.unknown(raw, TOP_KEYS, "")
    robot = _choice(where, raw, "robot", ROBOTS)
    camera = _choice(where, raw, "camera", CAMERAS)
    target = raw.get("target_xy")
    if target is not None:
        target = tuple(_numbers(where, "target_xy", target, 2))
    settings_table = raw.get("settings", {})
    settings = _override(where, Settings(), settings_table, "settings")
    agents_raw = raw.get("agents")
    if not isinstance(agents_raw, list) or not agents_raw:
        raise where.error("agents", "describe at least one agent as an [[agents]] table with its host")
    asked = _workspace_keys(where, settings_table.get("workspace", {}), "settings.workspace")
    agents = tuple(_agent(where, i, a, settings, asked, path.parent) for i, a in enumerate(agents_raw))
    _distinct(where, agents)
    ready = _ready(where, "ready_joints_deg", raw.get("ready_joints_deg"), settings.workspace, READY_Q)
    ready_q = tuple(_ready(where, f"agents[{i}].ready_joints_deg", a.get("ready_joints_deg"),
                           agents[i].workspace or settings.workspace, ready) for i, a in enumerate(agents_raw))
    return RigConfig(path, robot, camera, target, settings, agents, ready_q)


READY_Q = tuple(float(v) for v in np.radians(READY_Q_DEG))


def _ready(where: _Where, key: str, value: Any, workspace: Workspace, default: tuple[float, ...]) -> tuple[float, ...]:
    """A ready pose from the file: six joint angles in degrees (within +-360) that put the gripper's
    TCP inside the workspace, with the tool pointing at the floor; `default` when not set."""
    if value is None:
        return default
    degrees = _numbers(where, key, value, 6)
    if any(abs(d) > 360 for d in degrees):
        raise where.error(key, f"{shown(value)}: a UR5e joint turns at most +-360 deg")
    q = np.radians(degrees)
    T = ur5e.forward(q, pose_to_matrix(UR5eConfig.tcp_offset))
    why = workspace.violation(T[:3, 3])
    if why is not None:
        raise where.error(key, f"puts the gripper's TCP at ({', '.join(f'{v:.3f}' for v in T[:3, 3])}) m, where {why}")
    if T[2, 2] > -0.9:  # the tool's z axis in the base frame: about straight down, as every step begins
        raise where.error(key, f"leaves the tool {np.degrees(np.arccos(np.clip(-T[2, 2], -1, 1))):.0f} deg from "
                               "pointing at the floor: a ready pose has the tool pointing down")
    return tuple(float(v) for v in q)


def ready_joints(config: RigConfig | None, n_agents: int) -> list[np.ndarray]:
    """Each agent's ready pose (rad): the rig config's, or the UR5e's READY_Q_DEG."""
    if config is not None and len(config.ready_q) == n_agents:
        return [np.array(q) for q in config.ready_q]
    return [np.array(READY_Q) for _ in range(n_agents)]


def _choice(where: _Where, raw: dict, key: str, allowed: tuple[str, ...]) -> str | None:
    value = raw.get(key)
    if value is not None and (not isinstance(value, str) or value not in allowed):
        raise where.error(key, f"{shown(value)} is not one of {', '.join(allowed)}")
    return value


def _numbers(where: _Where, key: str, value: Any, n: int) -> list[float]:
    if not isinstance(value, list) or len(value) != n or not all(checks.is_number(v) for v in value):
        raise where.error(key, f"must be a list of {n} numbers, not {shown(value)}")
    return [float(v) for v in value]


def _is_number(v: Any) -> bool:
    return checks.is_number(v)


def _override(where: _Where, base, table: Any, prefix: str):
    """`base` (a dataclass) with the values in `table`; each checked against the type of its default."""
    if not isinstance(table, dict):
        raise where.error(prefix, f"must be a table ([{prefix}]), not {shown(table)}")
    defaults = {f.name: getattr(base, f.name) for f in fields(base)}
    where.unknown(table, tuple(defaults), prefix)
    changes = {key: _typed(where, f"{prefix}.{key}", defaults[key], value) for key, value in table.items()}
    try:  # the dataclass checks every field and the checks between them, against the UR5e's limits
        return replace(base, **changes)
    except InvalidValue as exc:
        raise where.error(f"{prefix}.{exc.key}", exc.why) from None


def _workspace_keys(where: _Where, table: Any, prefix: str) -> dict[str, str]:
    """The workspace fields a table sets, each with where (file: key); _override has checked the table."""
    return {key: where.where(f"{prefix}.{key}") for key in table} if isinstance(table, dict) else {}


def _typed(where: _Where, key: str, default: Any, value: Any):
    if isinstance(default, Workspace):
        return _override(where, default, value, key)
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise where.error(key, f"must be true or false, not {shown(value)}")
        return value
    if isinstance(default, int):
        if not isinstance(value, int) or isinstance(value, bool) or value < 0:
            raise where.error(key, f"must be a whole number >= 0, not {shown(value)}")
        return value
    if isinstance(default, float):
        if key.endswith(("speed", "acceleration")):  # a zero cap would ask the arm never to arrive
            return _positive(where, key, value)
        if not _is_number(value) or value < 0:
            raise where.error(key, f"must be a number >= 0, not {shown(value)}")
        return float(value)
    if isinstance(default, tuple):
        return tuple(_numbers(where, key, value, len(default)))
    raise where.error(key, "cannot be set from the config file")


def _agent(where: _Where, i: int, raw: Any, settings: Settings, asked: dict[str, str], folder: Path) -> AgentSpec:
    prefix = f"agents[{i}]"
    if not isinstance(raw, dict):
        raise where.error(prefix, "must be an [[agents]] table")
    where.unknown(raw, AGENT_KEYS, prefix)
    text = {}
    for key in ("name", "host", "camera_serial", "calibration", "record", "replay"):
        value = raw.get(key)
        if value is not None and (not isinstance(value, str) or not value.strip()):
            raise where.error(f"{prefix}.{key}", f"must be a non-empty string, not {shown(value)}")
        text[key] = value
    if text["host"] is None:
        raise where.error(f"{prefix}.host", "missing: the address of this arm's UR controller")
    if text["record"] is not None and text["replay"] is not None:
        raise where.error(f"{prefix}.replay", "an agent's camera either records or replays, not both")
    for key in ("calibration", "record", "replay"):  # paths are relative to the config file
        if text[key] is not None:
            text[key] = str(folder / text[key])
    limits = raw.get("limits", {})
    if not isinstance(limits, dict):
        raise where.error(f"{prefix}.limits", f"must be a table ([agents.limits]), not {shown(limits)}")
    where.unknown(limits, LIMIT_KEYS, f"{prefix}.limits")
    speed, acceleration = (_positive(where, f"{prefix}.limits.{k}", limits.get(k)) for k in LIMIT_KEYS[:2])
    workspace = None
    if "workspace" in limits:
        workspace = _override(where, settings.workspace, limits["workspace"], f"{prefix}.limits.workspace")
        asked = {**asked, **_workspace_keys(where, limits["workspace"], f"{prefix}.limits.workspace")}
    elif asked:  # [settings.workspace] asked for these: they bound this arm's guard too
        workspace = settings.workspace
    keys = {"max_speed": f"{prefix}.limits.max_speed", "max_acceleration": f"{prefix}.limits.max_acceleration",
            "rope_length_m": f"{prefix}.rope_length_m", "workspace": f"{prefix}.limits.workspace"}
    try:  # AgentSpec checks its caps against the UR5e's limits
        return AgentSpec(name=text["name"] or f"agent{i}", host=text["host"], camera_serial=text["camera_serial"],
                         calibration=text["calibration"], record=text["record"], replay=text["replay"],
                         max_speed=speed, max_acceleration=acceleration, workspace=workspace,
                         rope_length_m=_positive(where, f"{prefix}.rope_length_m", raw.get("rope_length_m")),
                         workspace_keys=tuple(asked.items()))
    except InvalidValue as exc:
        raise where.error(keys.get(exc.key, f"{prefix}.{exc.key}"), exc.why) from None


def _positive(where: _Where, key: str, value: Any) -> float | None:
    if value is None:
        return None
    if not _is_number(value) or value <= 0:
        raise where.error(key, f"must be a number > 0, not {shown(value)}")
    return float(value)


def _distinct(where: _Where, agents: tuple[AgentSpec, ...]) -> None:
    for key in ("name", "host", "camera_serial"):
        seen: dict[str, int] = {}
        for i, agent in enumerate(agents):
            value = getattr(agent, key)
            if value is not None and value in seen:
                raise where.error(f"agents[{i}].{key}", f"{shown(value)} is also agents[{seen[value]}]'s")
            seen[value] = i


# --- from the command line and the file to a rig request ------------------------------------------

def hardware_request(config: RigConfig | None, robot: str | None, camera: str | None, hosts: list[str],
                     serials: list[str], record: str | None, replay: str | None,
                     confirm: Callable[[str], bool] = never_confirms) -> tuple[RigRequest, Settings]:
    """The rig request and settings for a run on UR5e arms: the config file's, with the flags over it."""
    robot = robot or (config.robot if config else None)
    camera = camera or (config.camera if config else None)
    if robot is None or camera is None:
        missing = "--robot ur5e" if robot is None else "--camera d455|fake"
        raise UserError(f"say which {'robot' if robot is None else 'camera'}: {missing}, or set it in the rig config")
    if robot != "ur5e":
        raise UserError(f"--robot {robot!r} is not supported; the supported robot is ur5e")
    if camera not in CAMERAS:
        raise UserError(f"--camera {camera!r} is not supported; use d455, or fake for the simulated camera")
    agents = list(config.agents) if config else []
    if hosts:
        if agents and len(hosts) != len(agents):
            raise UserError(f"{len(hosts)} --host given, but {config.path} describes {len(agents)} agents")
        agents = [replace(agents[i], host=h) if agents else AgentSpec(f"agent{i}", h) for i, h in enumerate(hosts)]
    if not agents:
        raise UserError("--robot ur5e needs the arms' addresses: --host H (once per arm) or --config rig.toml")
    if serials:
        if len(serials) != len(agents):
            raise UserError(f"{len(serials)} --serial given for {len(agents)} agents: give one per agent")
        agents = [replace(a, camera_serial=s) for a, s in zip(agents, serials)]
    if record or replay:
        if len(agents) != 1:
            raise UserError("--record and --replay name one camera's file: with several agents set record or "
                            "replay per agent in the rig config")
        if record and replay:
            raise UserError("--record and --replay together: a camera either records or replays")
        agents = [replace(agents[0], record=record, replay=replay)]
    if camera == "fake":
        if any(a.record or a.replay or a.camera_serial for a in agents):
            raise UserError("--camera fake renders the simulated world: --serial, --record and --replay are for d455")
        for a in agents:  # the simulated world tells the emulated gripper about its ropes: no real URCap
            if not _loopback(a.host):
                raise UserError(f"--camera fake runs against emulated controllers (deri sim-controller) on "
                                f"loopback addresses such as 127.0.0.2, not {a.host}")
    if camera == "d455":
        where = config.path if config else "--config rig.toml"
        if config is None or config.target_xy is None:
            raise UserError(f"--camera d455 needs the target in the world frame: target_xy in {where} "
                            "(see configs/rig.example.toml)")
        for a in agents:
            if a.calibration is None:
                raise UserError(f"--camera d455 needs each agent's calibration file (deri calibrate): set "
                                f"calibration for agent {a.name} in {where}")
    hosts_seen = [a.host for a in agents]
    if len(set(hosts_seen)) != len(hosts_seen):
        raise UserError(f"every arm needs its own controller, but hosts repeat: {', '.join(hosts_seen)}")
    settings = config.settings if config else Settings()
    request = RigRequest(fake=False, robot=robot, camera=camera, n_agents=len(agents), agents=tuple(agents),
                         target_xy=config.target_xy if config else None, confirm=confirm)
    return request, settings


def _loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
