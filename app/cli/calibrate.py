"""`deri calibrate`: the calibration wizard, and `--check FILE` to validate a calibration file."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from app.core.errors import UserError

from app.cli.common import console
ALL_STEPS = "camera,handeye,ground,colours,glove,reach,world"


def calibrate(
    fake: bool = typer.Option(False, "--fake", help="Calibrate the MuJoCo stand-in rig."),
    robot: Optional[str] = typer.Option(None, "--robot", help="Robot type: ur5e."),
    camera: Optional[str] = typer.Option(None, "--camera", help="Camera type: d455."),
    host: Optional[List[str]] = typer.Option(None, "--host", help="UR controller address; one per agent."),
    serial: Optional[List[str]] = typer.Option(None, "--serial", help="D455 serial; one per --host."),
    agents: int = typer.Option(1, "--agents", min=1, max=6, help="Agents in the fake world (--fake)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Fake world to calibrate (--fake)."),
    out: Path = typer.Option(Path("calibration_files"), "--out", help="Folder of the per-agent calibration files."),
    yes: bool = typer.Option(False, "--yes", help="Take every default and confirm every prompt."),
    steps: str = typer.Option(ALL_STEPS, "--steps", help="Steps to run, comma-separated; the others keep their part."),
    check: Optional[Path] = typer.Option(None, "--check", help="Only validate this calibration file and summarise it."),
) -> None:
    """Calibrate each agent: camera, camera to base, ground plane, colours, the partner's glove, reach, shared
    world frame."""
    if check is not None:
        check_file(check)
        return
    from app.core.settings import Settings
    from calibration.wizard import Wizard, WizardIO, open_devices, parse_steps

    chosen = parse_steps(steps)
    hosts, serials = list(host or []), list(serial or [])
    if fake and (robot or camera or hosts or serials):
        raise UserError("--fake calibrates the MuJoCo rig: drop --robot, --camera, --host and --serial")
    if not fake:
        if robot is None:
            raise UserError("say what to calibrate: --fake, or --robot ur5e --camera d455 --host H")
        if robot != "ur5e":
            raise UserError(f"--robot {robot!r} is not supported; the supported robot is ur5e")
        if camera != "d455":
            raise UserError(f"--camera {camera!r} is not supported; the supported camera is d455")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"cannot create --out {out}: {exc.strerror or exc}") from None
    io = WizardIO(console, yes)
    settings = Settings()
    io.panel("deri calibrate", f"{'fake MuJoCo rig' if fake else 'UR5e + D455 at ' + ', '.join(hosts)}; "
             f"steps {', '.join(chosen)}; files and previews in {out}")
    devices = open_devices(fake, agents, seed, hosts, serials, settings, io)
    try:
        paths = Wizard(devices, settings, out, io).run(chosen)
    finally:
        devices.close()
    for path in paths:
        console.print(f"wrote {path}")
        if _all_parts_present(path):
            summarise(path)
        else:
            console.print("  (not every step has been run yet: deri calibrate --check tells what is missing)")


def _all_parts_present(path: Path) -> bool:
    from calibration.files import REQUIRED, read_record

    record = read_record(path)
    return all(record.get(key) is not None for key in REQUIRED)


def check_file(path: Path) -> None:
    summarise(path)
    console.print(escape(f"{path}: valid"))


def summarise(path: Path) -> None:
    from calibration.files import load_calibration

    calibration, extras = load_calibration(path)
    # The file's own strings (agent, host, serial, dates) print as text, never as console markup.
    table = Table(title=escape(f"{extras['agent']}: {path}"))
    table.add_column("part")
    table.add_column("value")
    p = calibration.T_base_cam[:3, 3]
    w = calibration.T_world_base[:3, 3]
    k = extras["intrinsics"]
    n, d = calibration.ground_plane[:3], calibration.ground_plane[3]
    ws = extras["workspace"]
    t = extras["colour_thresholds"]
    table.add_row("updated", escape(str(extras["updated"])))
    table.add_row("robot host", escape(str(extras["robot_host"])))
    table.add_row("camera", escape(f"{extras['camera_serial']}: {k['width']:.0f}x{k['height']:.0f}, fx {k['fx']:.1f}, "
                                   f"depth unit {extras['depth_scale_m'] * 1000:g} mm"))
    table.add_row("camera in base", f"({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m; residual "
                  f"{extras['handeye_residual_mm']:.2f} mm / {extras['handeye_residual_deg']:.3f} deg over "
                  f"{extras['handeye_poses']:.0f} poses")
    table.add_row("ground plane", f"n ({n[0]:.4f}, {n[1]:.4f}, {n[2]:.4f}), d {d:.4f} m; RMS {extras['ground_rms_mm']:.2f} mm")
    table.add_row("base in world", f"({w[0]:.3f}, {w[1]:.3f}, {w[2]:.3f}) m, yaw "
                  f"{np.degrees(np.arctan2(calibration.T_world_base[1, 0], calibration.T_world_base[0, 0])):.1f} deg")
    table.add_row("colours", f"rope hue {t.rope.hue}, object {t.object.hue}, indicator {t.indicator.hue}")
    glove = extras["glove"]
    table.add_row("glove", "not calibrated (--human camera needs it: --steps glove)" if glove is None else
                  f"hue {glove.hue}, sat >= {glove.sat_min}, val >= {glove.val_min}")
    table.add_row("workspace", f"box ({', '.join(f'{v:g}' for v in ws.box_min)}) to ({', '.join(f'{v:g}' for v in ws.box_max)}) m"
                  f", reach {ws.reach:.3f} m, margin {extras['reach_margin']:g} m")
    console.print(table)
