"""The calibration wizard's steps, the same for the lab and the fake world.

Each step reads frames and moves arms through the devices, writes preview PNGs, and returns the
parts of each agent's calibration record it owns (calibration/files.py: STEP_KEYS). The record is
written after every step, so a later step failing keeps what was done, and a step re-run alone
replaces only its own part.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.panel import Panel
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn
from rich.table import Table
from rich.text import Text

from app.core.errors import UserError
from app.core.frames import Frame
from app.hardware.motion_guard import PoseRefused
from app.perception.segmentation import segment
from calibration import files
from calibration.charuco import FLOOR_BOARD, FLOOR_UPSCALE, GRIPPER_BOARD, draw_detection, find_board
from calibration.colours import fit_glove, fit_thresholds, overlay
from calibration.devices import CalibrationDevices
from calibration.ground import fit_ground, plane_tilt_deg
from calibration.handeye import (MAX_RESIDUAL_DEG, MAX_RESIDUAL_MM, MIN_GOOD_POSES, choose_poses,
                                 rotation_angle_deg, solve_hand_eye)
from calibration.reach import check_reach
from calibration.world_frame import base_in_world

STEPS = ("camera", "handeye", "ground", "colours", "glove", "reach", "world")
WARMUP_FRAMES = 15  # auto exposure settles within half a second at 30 fps
CALIBRATION_SPEED = 0.1  # m/s between board poses: slow enough to stop by hand
MAX_REDO = 3


@dataclass
class WizardIO:
    """Prompts and messages; with `yes` every prompt takes its default and every question is confirmed."""

    console: Console
    yes: bool

    def say(self, text: str) -> None:
        self.console.print(text, highlight=False, markup=False)  # "[sim]" is text, not a style

    def confirm(self, text: str, default: bool = True) -> bool:
        if self.yes:
            self.console.print(f"{escape(text)} [dim](--yes)[/]", highlight=False)
            return True
        return typer.confirm(text, default=default)

    def choose(self, text: str, default: bool) -> bool:
        """A yes/no choice (not a confirmation): --yes takes its default."""
        if self.yes:
            self.console.print(f"{escape(text)} [dim](--yes: {'yes' if default else 'no'})[/]", highlight=False)
            return default
        return typer.confirm(text, default=default)

    def ask(self, text: str, default: str) -> str:
        if self.yes:
            return default
        return typer.prompt(text, default=default)

    def panel(self, title: str, body: str) -> None:
        self.console.print(Panel(Text(body), title=title, expand=False))


@dataclass
class Wizard:
    devices: CalibrationDevices
    settings: object
    out: Path
    io: WizardIO
    records: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.records = [self._load_or_new(a.name, a.robot_host) for a in self.devices.agents]

    def path(self, i: int) -> Path:
        return self.out / f"{self.devices.agents[i].name}.json"

    def _load_or_new(self, name: str, host: str | None) -> dict:
        path = self.out / f"{name}.json"
        if not path.exists():
            return files.empty_record(name, host)
        record = files.read_record(path)
        for key in ("format", "version"):
            if record.get(key) != {"format": files.FORMAT, "version": files.VERSION}[key]:
                raise UserError(f"{path}: {key} is {record.get(key)!r}, not a calibration file this deri "
                                f"writes ({files.FORMAT} version {files.VERSION}); move it away to start afresh")
        self.io.say(f"updating {path} (steps not run now keep their part)")
        return record

    def run(self, steps: list[str]) -> list[Path]:
        for step in steps:
            run_step = getattr(self, f"step_{step}")
            self.io.console.rule(f"[bold]{step}")
            updates: list[dict] = run_step()
            for i, part in enumerate(updates):
                if part:
                    self.records[i].update(part)
                    self.records[i]["robot"] = {"host": self.devices.agents[i].robot_host}
                    files.write_record(self.path(i), self.records[i])
        return [self.path(i) for i in range(len(self.records))]

    # ---- helpers ------------------------------------------------------------------------------

    def _png(self, name: str, rgb: np.ndarray) -> Path:
        path = self.out / name
        cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        return path

    def _fresh_frame(self, i: int) -> Frame:
        """A frame taken after the arm stopped: the first one read may predate the motion."""
        self.devices.settle()
        camera = self.devices.agents[i].camera
        camera.read()
        return camera.read()

    def _T_base_cam(self, i: int, needed_by: str) -> np.ndarray:
        T = self.records[i].get("T_base_cam")
        if T is None:
            raise UserError(f"{self.devices.agents[i].name}: the {needed_by} step needs the camera-to-base "
                            "calibration first: run --steps handeye")
        return np.array(T, dtype=float)

    def _clear_views(self) -> None:
        for i, agent in enumerate(self.devices.agents):
            self.devices.stage.clear_view(i, agent.arm, self.settings.retreat_xyz)

    # ---- 1. camera ----------------------------------------------------------------------------

    def step_camera(self) -> list[dict]:
        parts = []
        for i, agent in enumerate(self.devices.agents):
            for _ in range(WARMUP_FRAMES):
                frame = agent.camera.read()
            k = frame.intrinsics
            valid = frame.depth_m[frame.depth_m > 0]
            if valid.size == 0:
                raise UserError(f"{agent.name}: the camera delivers no depth at all (lens covered? USB 2?)")
            unit = _depth_unit(valid)
            preview = self._png(f"{agent.name}_camera.png", _camera_preview(frame))
            self.io.panel(f"{agent.name}: camera {agent.camera_serial}",
                          f"{k.width} x {k.height}, fx {k.fx:.1f} fy {k.fy:.1f} px, centre ({k.cx:.1f}, {k.cy:.1f})\n"
                          f"depth unit {unit * 1000:g} mm, valid depth {100 * valid.size / frame.depth_m.size:.1f} % "
                          f"of pixels, median {np.median(valid):.2f} m\npreview: {preview}")
            parts.append({"camera": {"serial": agent.camera_serial,
                                     "intrinsics": {"width": k.width, "height": k.height, "fx": k.fx, "fy": k.fy,
                                                    "cx": k.cx, "cy": k.cy},
                                     "depth_scale_m": unit}})
        return parts

    # ---- 2. camera to robot base --------------------------------------------------------------

    def step_handeye(self) -> list[dict]:
        parts = []
        for i, agent in enumerate(self.devices.agents):
            start = self.devices.stage.present_gripper_board(i, agent.arm)
            poses = choose_poses(start, self.settings.workspace, self.devices.T_flange_tcp)
            self.io.panel(f"{agent.name}: camera to base", f"{len(poses)} board poses around the start pose, "
                          f"all inside the workspace box and reach, at {CALIBRATION_SPEED} m/s.")
            if not self.io.confirm(f"{agent.name}: move the arm through {len(poses)} poses?"):
                raise UserError("calibration stopped: the arm was not allowed to move")
            tcp, boards, best = [], [], None
            with _progress(self.io.console) as bar:
                task = bar.add_task(f"{agent.name} poses", total=len(poses))
                for k, T in enumerate(poses):
                    try:
                        agent.arm.move_linear(T, CALIBRATION_SPEED)
                    except PoseRefused as exc:
                        bar.console.print(f"  pose {k + 1}: skipped, {exc}", highlight=False)
                        bar.advance(task)
                        continue
                    frame = self._fresh_frame(i)
                    seen = find_board(GRIPPER_BOARD, frame)
                    if seen is None:
                        bar.console.print(f"  pose {k + 1}: board not found, skipped", highlight=False)
                    else:
                        tcp.append(agent.arm.tcp_pose())
                        boards.append(seen)
                        if best is None or seen.n_corners > best[1].n_corners:
                            best = (frame, seen)
                    bar.advance(task)
            agent.arm.move_linear(start, CALIBRATION_SPEED)  # back where the person put it
            if len(boards) < MIN_GOOD_POSES:
                raise UserError(f"{agent.name}: camera to base: only {len(boards)} of {len(poses)} poses saw the "
                                f"board; at least {MIN_GOOD_POSES} are needed (does the board face the camera, "
                                "is it lit, is it all in view?)")
            result = solve_hand_eye(tcp, boards, best[0].intrinsics.matrix())
            preview = self._png(f"{agent.name}_handeye.png", draw_detection(*best))
            table = Table(title=f"{agent.name}: camera to base, {result.n_poses} of {len(poses)} poses")
            for col in ("pose", "corners", "mm", "deg"):
                table.add_column(col, justify="right")
            for k, (seen, (mm, deg)) in enumerate(zip(boards, result.per_pose)):
                table.add_row(str(k + 1), str(seen.n_corners), f"{mm:.2f}", f"{deg:.3f}")
            table.add_row("RMS", "", f"{result.residual_mm:.2f}", f"{result.residual_deg:.3f}")
            self.io.console.print(table)
            p = result.T_base_cam[:3, 3]
            self.io.say(f"camera at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m in the base frame; reprojection "
                        f"{result.reprojection_px:.3f} px; preview: {preview}")
            if self.devices.scene is not None:  # the fake rig knows the answer: say how close we came
                truth = self.devices.scene.true_T_base_cam()
                self.io.say(f"[sim] against the simulator's camera: "
                            f"{1000 * np.linalg.norm(result.T_base_cam[:3, 3] - truth[:3, 3]):.2f} mm, "
                            f"{rotation_angle_deg(result.T_base_cam[:3, :3].T @ truth[:3, :3]):.3f} deg off")
            if not result.acceptable():
                raise UserError(f"{agent.name}: camera to base residual {result.residual_mm:.1f} mm / "
                                f"{result.residual_deg:.2f} deg is above the limit {MAX_RESIDUAL_MM:g} mm / "
                                f"{MAX_RESIDUAL_DEG:g} deg; not saved (is the board loose on the gripper?)")
            parts.append({"T_base_cam": files.matrix_to_json(result.T_base_cam),
                          "handeye": {"residual_mm": result.residual_mm, "residual_deg": result.residual_deg,
                                      "reprojection_px": result.reprojection_px, "n_poses": result.n_poses,
                                      "T_tcp_board": files.matrix_to_json(result.T_tcp_board),
                                      "board": _board_json(GRIPPER_BOARD)}})
        return parts

    # ---- 3. ground plane ----------------------------------------------------------------------

    def step_ground(self) -> list[dict]:
        T_base_cams = [self._T_base_cam(i, "ground") for i in range(len(self.devices.agents))]  # before moving
        self._clear_views()
        self.devices.stage.arrange(frozenset(), "ground plane")
        parts = []
        for i, agent in enumerate(self.devices.agents):
            T_base_cam = T_base_cams[i]
            frame = self._fresh_frame(i)
            fit = fit_ground(frame, T_base_cam)
            preview = frame.rgb.copy()
            preview[fit.inliers_px[:, 1], fit.inliers_px[:, 0]] = (0, 200, 255)
            path = self._png(f"{agent.name}_ground.png", preview)
            n, d = fit.plane[:3], fit.plane[3]
            self.io.panel(f"{agent.name}: ground plane",
                          f"normal ({n[0]:.4f}, {n[1]:.4f}, {n[2]:.4f}), {1000 * -d:.1f} mm above the base's z = 0, "
                          f"tilt {plane_tilt_deg(fit.plane):.3f} deg\nRMS residual {fit.rms_mm:.2f} mm over "
                          f"{100 * fit.inlier_fraction:.1f} % of {fit.n_points} depth points\npreview: {path}")
            parts.append({"ground_plane": [float(v) for v in fit.plane],
                          "ground": {"rms_mm": fit.rms_mm, "inlier_fraction": fit.inlier_fraction,
                                     "tilt_deg": plane_tilt_deg(fit.plane)}})
        return parts

    # ---- 4. colour thresholds -----------------------------------------------------------------

    def step_colours(self) -> list[dict]:
        self._clear_views()
        sequence = [frozenset(), frozenset({"rope"}), frozenset({"rope", "box"}),
                    frozenset({"rope", "box", "indicator"})]
        words = ["empty floor", "rope placed", "box placed", "indicator placed"]
        agents = self.devices.agents
        for attempt in range(1, MAX_REDO + 1):
            frames: list[list[Frame]] = [[] for _ in agents]
            for visible, what in zip(sequence, words):
                self.devices.stage.arrange(visible, f"colour thresholds, {what}")
                for i in range(len(agents)):
                    frames[i].append(self._fresh_frame(i))
            fitted, lines = [], []
            for i, agent in enumerate(agents):
                # No glove is placed here: the glove range stays the default one.
                thresholds, masks = fit_thresholds(*(f.rgb for f in frames[i]))
                labels = segment(frames[i][-1], thresholds)
                found = {name: int(np.count_nonzero(labels == label)) for name, label in
                         (("rope", 1), ("object", 2), ("indicator", 3))}
                false_floor = int(np.count_nonzero(segment(frames[i][0], thresholds)))
                path = self._png(f"{agent.name}_colours.png", overlay(frames[i][-1].rgb, masks))
                fitted.append(thresholds)
                lines.append(f"{agent.name}: " + ", ".join(
                    f"{name} hue {r.hue[0]}-{r.hue[1]} sat>={r.sat_min} val>={r.val_min} "
                    f"({found[name]} px, mask {int(masks[name].sum())} px)"
                    for name, r in (("rope", thresholds.rope), ("object", thresholds.object),
                                    ("indicator", thresholds.indicator)))
                    + f"; {false_floor} px of the empty floor pass\n  preview: {path}")
            self.io.panel("colour thresholds", "\n".join(lines))
            if self.io.confirm("accept these thresholds?"):
                return [{"colour_thresholds": files.thresholds_to_json(t)} for t in fitted]
            self.io.say(f"redo {attempt} of {MAX_REDO}: the items are taken away and placed again")
        raise UserError(f"colour thresholds: not accepted after {MAX_REDO} tries; nothing saved")

    # ---- 4b. the human partner's glove --------------------------------------------------------

    def step_glove(self) -> list[dict]:
        """The glove's colour range, fitted as the other colours are: the empty floor, then a gloved
        hand held in view; checked against the scene with rope, box and indicator (no glove)."""
        self._clear_views()
        agents = self.devices.agents
        for attempt in range(1, MAX_REDO + 1):
            frames: list[list[Frame]] = [[] for _ in agents]
            for visible, what in ((frozenset(), "empty floor"), (frozenset({"glove"}), "gloved hand in view"),
                                  (frozenset({"rope", "box", "indicator"}), "the scene without the glove")):
                self.devices.stage.arrange(visible, f"glove colour, {what}")
                for i in range(len(agents)):
                    frames[i].append(self._fresh_frame(i))
            fitted, lines = [], []
            for i, agent in enumerate(agents):
                glove, mask, false_pixels = fit_glove(*(f.rgb for f in frames[i]))
                path = self._png(f"{agent.name}_glove.png", overlay(frames[i][1].rgb, {"glove": mask}))
                fitted.append((glove, int(mask.sum()), false_pixels))
                lines.append(f"{agent.name}: glove hue {glove.hue[0]}-{glove.hue[1]} sat>={glove.sat_min} "
                             f"val>={glove.val_min} (mask {int(mask.sum())} px); {false_pixels} px of the scene "
                             f"without it pass\n  preview: {path}")
            self.io.panel("glove colour", "\n".join(lines))
            if self.io.confirm("accept this glove colour?"):
                return [{"glove": {"range": {"hue": list(g.hue), "sat_min": g.sat_min, "val_min": g.val_min},
                                   "mask_pixels": n, "scene_pixels_passing": false}} for g, n, false in fitted]
            self.io.say(f"redo {attempt} of {MAX_REDO}: the glove is taken away and shown again")
        raise UserError(f"glove colour: not accepted after {MAX_REDO} tries; nothing saved")

    # ---- 5. reach and workspace ---------------------------------------------------------------

    def step_reach(self) -> list[dict]:
        s = self.settings
        ws = s.workspace
        lo = self.io.ask("workspace box minimum x y z (m, base frame)", " ".join(f"{v:g}" for v in ws.box_min))
        hi = self.io.ask("workspace box maximum x y z (m, base frame)", " ".join(f"{v:g}" for v in ws.box_max))
        from dataclasses import replace

        ws = replace(ws, box_min=_xyz(lo, "box minimum"), box_max=_xyz(hi, "box maximum"))
        if np.any(np.array(ws.box_min) >= np.array(ws.box_max)):
            raise UserError("workspace: the box minimum must be below the maximum on every axis")
        with self.io.console.status("checking the workspace against the UR5e kinematics"):
            report = check_reach(ws, s.reach_margin, s.grasp_height, self.devices.T_flange_tcp)
        body = (f"box {ws.box_min} to {ws.box_max} m, reach {ws.reach:.3f} m from the shoulder, min radius "
                f"{ws.min_radius:.3f} m\n{report.n_checked} admissible points checked, "
                f"{len(report.unreachable)} without a tool-down joint solution\n"
                f"floor reach at grasp height: kinematics {report.kinematic_reach_m:.3f} m, reachability map "
                f"{report.map_reach_m:.3f} m (reach - margin {s.reach_margin:g} m)")
        if report.unreachable:
            centre = np.array(ws.centre)
            worst = min(float(np.linalg.norm(np.array(p) - centre)) for p in report.unreachable)
            body += f"\nfirst unreachable points: {report.unreachable[:3]}"
            self.io.panel("reach and workspace", body)
            suggested = np.floor((worst - 0.005) * 100) / 100
            # The arm refuses those poses anyway (no joint solution), so keeping the reach is safe; a
            # smaller one would also shrink the floor the reachability map offers.
            if self.io.choose(f"use a reach of {suggested:.2f} m instead (every sampled point within it is "
                              "reachable, but the floor reach shrinks too)?", default=False):
                ws = replace(ws, reach=float(suggested))
                report = check_reach(ws, s.reach_margin, s.grasp_height, self.devices.T_flange_tcp)
                self.io.say(f"with reach {ws.reach:.2f} m: {len(report.unreachable)} of {report.n_checked} "
                            "points unreachable")
        else:
            self.io.panel("reach and workspace", body)
        if report.map_reach_m > report.kinematic_reach_m:
            raise UserError(f"reach: the reachability map's {report.map_reach_m:.3f} m exceeds what the arm reaches "
                            f"at grasp height ({report.kinematic_reach_m:.3f} m); raise reach_margin")
        part = {"workspace": dict(files.workspace_to_json(ws, s.reach_margin),
                                  unreachable_samples=len(report.unreachable), samples=report.n_checked,
                                  kinematic_floor_reach_m=report.kinematic_reach_m)}
        return [part for _ in self.devices.agents]

    # ---- several agents: each base in the shared world ----------------------------------------

    def step_world(self) -> list[dict]:
        agents = self.devices.agents
        if len(agents) == 1:
            self.io.say(f"{agents[0].name}: one agent, so its base frame is the world frame")
            return [{"T_world_base": files.matrix_to_json(np.eye(4)),
                     "world": {"method": "single agent: the base frame is the world frame"}}]
        T_base_cams = [self._T_base_cam(i, "world") for i in range(len(agents))]
        planes = []
        for i, agent in enumerate(agents):
            if self.records[i].get("ground_plane") is None:
                raise UserError(f"{agent.name}: the world step needs the ground plane first: run --steps ground")
            planes.append(np.array(self.records[i]["ground_plane"], dtype=float))
        self._clear_views()
        self.devices.stage.arrange(frozenset({"floor_board"}), "shared world frame")
        parts, lines = [], []
        for i, agent in enumerate(agents):
            frame = self._fresh_frame(i)
            seen = find_board(FLOOR_BOARD, frame, upscale=FLOOR_UPSCALE)
            if seen is None:
                raise UserError(f"{agent.name}: the floor mat is not in the camera's view; every camera must see it")
            T_world_base, rms_mm = base_in_world(seen, frame.intrinsics.matrix(), T_base_cams[i], planes[i])
            path = self._png(f"{agent.name}_world.png", draw_detection(frame, seen))
            p = T_world_base[:3, 3]
            yaw = np.degrees(np.arctan2(T_world_base[1, 0], T_world_base[0, 0]))
            lines.append(f"{agent.name}: base at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, yaw {yaw:.2f} deg, "
                         f"{seen.n_corners} corners fitted to {rms_mm:.1f} mm RMS\n  preview: {path}")
            parts.append({"T_world_base": files.matrix_to_json(T_world_base),
                          "world": {"method": "floor ChArUco mat seen by every camera, corners cut with the "
                                              "ground plane", "n_corners": seen.n_corners, "rms_mm": rms_mm,
                                    "board": _board_json(FLOOR_BOARD)}})
        if self.devices.scene is not None:
            truth = [self.devices.scene.true_T_world_base(i) for i in range(len(agents))]
            found = [np.array(part["T_world_base"]) for part in parts]
            for i in range(1, len(agents)):
                rel, true_rel = np.linalg.inv(found[0]) @ found[i], np.linalg.inv(truth[0]) @ truth[i]
                lines.append(f"[sim] {agents[i].name} seen from {agents[0].name}, against the simulator: "
                             f"{1000 * np.linalg.norm(rel[:3, 3] - true_rel[:3, 3]):.2f} mm, "
                             f"{rotation_angle_deg(rel[:3, :3].T @ true_rel[:3, :3]):.3f} deg off")
        self.io.panel("shared world frame", "\n".join(lines))
        return parts


# ---- small helpers ------------------------------------------------------------------------------


def _progress(console: Console) -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console,
                    transient=False)


def _depth_unit(valid: np.ndarray) -> float:
    """The depth stream's step size (the device's depth scale): the smallest gap between its values."""
    values = np.unique(valid[: 200_000].astype(np.float64))
    gaps = np.diff(values)
    gaps = gaps[gaps > 1e-7]
    return float(f"{gaps.min():.3g}") if gaps.size else 0.0


def _camera_preview(frame: Frame) -> np.ndarray:
    depth = frame.depth_m
    valid = depth > 0
    top = np.percentile(depth[valid], 98) if valid.any() else 1.0
    scaled = np.clip(depth / top * 255, 0, 255).astype(np.uint8)
    coloured = cv2.cvtColor(cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO), cv2.COLOR_BGR2RGB)
    coloured[~valid] = 0
    return np.hstack([frame.rgb, coloured])


def _board_json(spec) -> dict:
    return {"squares": list(spec.squares), "square_m": spec.square_m, "marker_m": spec.marker_m,
            "first_id": spec.first_id}


def _xyz(text: str, what: str) -> tuple[float, float, float]:
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        values = ()
    if len(values) != 3:
        raise UserError(f"workspace {what}: expected three numbers x y z, got {text!r}")
    return values


def open_devices(fake: bool, agents: int, seed: int, hosts: list[str], serials: list[str], settings,
                 io: WizardIO) -> CalibrationDevices:
    from calibration.devices import open_fake_devices, open_lab_devices

    if fake:
        return open_fake_devices(agents, seed, settings, io.say)
    return open_lab_devices(hosts, serials, settings, io.say, io.confirm)


def parse_steps(text: str) -> list[str]:
    steps = [s.strip() for s in text.split(",") if s.strip()]
    unknown = [s for s in steps if s not in STEPS]
    if unknown or not steps:
        raise UserError(f"--steps: unknown step {unknown[0]!r}; the steps are {','.join(STEPS)}" if unknown
                        else f"--steps: name at least one of {','.join(STEPS)}")
    return [s for s in STEPS if s in steps]  # always in the wizard's order: later steps use earlier ones

