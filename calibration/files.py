"""The calibration file: one JSON file per agent, versioned, plain 4x4 transforms.

Every key is always present; a part not calibrated yet holds null, so a file written after some
steps says plainly what is still missing. The loader checks every field and names the first bad
one in a UserError: a file that loads is one perception can trust. Beyond types, it refuses what no
camera or UR5e can be: intrinsics with a focal length <= 0 or a field of view outside 1-170 degrees,
a principal point outside the image, an image size <= 0; a depth unit outside 1 um - 1 cm; a workspace
that app/core/workspace.py refuses (a reach <= 0 or beyond the UR5e's, a negative minimum radius, an
inverted box, one below the floor); a reach margin that leaves no reach. The file is read bounded
(app.core.files: at most 1 MiB, nested at most 32 deep), so a hostile one is one line too.
"""

from __future__ import annotations

import json
import math
import re
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from app.core.errors import InvalidValue, UserError, one_line, shown
from app.core.files import SMALL_FILE_BYTES, load_json
from app.perception.segmentation import ColourThresholds, HSVRange
from app.core import checks
from app.core.workspace import Workspace
from calibration.agent_calibration import AgentCalibration

FORMAT = "deri-calibration"
VERSION = 1
ORTHONORMAL_TOL = 1e-4
MAX_IMAGE_PX = 16384  # a D455 streams at most 1280 x 800
FOV_DEG = (1.0, 170.0)  # horizontal and vertical fields of view a real camera can have (a D455: 87 x 58 deg)
DEPTH_SCALE_M = (1e-6, 0.01)  # one depth unit: a RealSense's is 1 mm by default, 0.1 mm at its finest
MAX_CAMERA_DISTANCE_M = 10.0  # from the base: beyond a D455's depth range
MAX_TEXT = 200  # characters of a name, serial, host or date

# Which step fills which part, so that re-running one step replaces only its part.
STEP_KEYS = {
    "camera": ("camera",),
    "handeye": ("T_base_cam", "handeye"),
    "ground": ("ground_plane", "ground"),
    "colours": ("colour_thresholds",),
    "reach": ("workspace",),
    "world": ("T_world_base", "world"),
    "glove": ("glove",),
}
# Only a run with a human partner watched by camera needs the glove's colour (app/rig/devices.py).
OPTIONAL_STEPS = ("glove",)
REQUIRED = ("format", "version", "agent", "created", "updated", "robot",
            *(k for step, ks in STEP_KEYS.items() if step not in OPTIONAL_STEPS for k in ks))


def empty_record(agent: str, robot_host: str | None) -> dict[str, Any]:
    now = _now()
    record: dict[str, Any] = {"format": FORMAT, "version": VERSION, "agent": agent, "created": now, "updated": now,
                              "robot": {"host": robot_host}}
    for keys in STEP_KEYS.values():
        for key in keys:
            record[key] = None
    return record


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def read_record(path: Path) -> dict[str, Any]:
    """The raw JSON object of a calibration file (checked only for being one), read bounded: at most
    1 MiB, nested at most 32 deep, numbers Python converts; anything else is one line naming the file."""
    data = load_json(path, SMALL_FILE_BYTES, label=f"calibration file {path}")
    if not isinstance(data, dict):
        raise UserError(one_line(f"calibration file {path}: expected a JSON object at the top"))
    return data


def write_record(path: Path, record: dict[str, Any]) -> None:
    record = dict(record, updated=_now())
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    # One line per list of numbers (a matrix row, a vector): readable, and diffs show what changed.
    text = re.sub(r"\[\s+([^\[\]{}\"]*?)\s+\]", lambda m: "[" + ", ".join(v.strip() for v in m.group(1).split(",")) + "]",
                  json.dumps(record, indent=2))
    tmp.write_text(text + "\n")
    tmp.replace(path)  # never a half-written calibration file


def matrix_to_json(T: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(T)]


def thresholds_to_json(t: ColourThresholds) -> dict:
    return {name: {"hue": list(r.hue), "sat_min": r.sat_min, "val_min": r.val_min}
            for name, r in (("rope", t.rope), ("object", t.object), ("indicator", t.indicator), ("hand", t.hand))}


def workspace_to_json(w: Workspace, reach_margin: float) -> dict:
    return {"box_min": list(w.box_min), "box_max": list(w.box_max), "reach": w.reach,
            "min_radius": w.min_radius, "centre": list(w.centre), "reach_margin": reach_margin}


# ---- validation -------------------------------------------------------------------------------


class _Checker:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, field: str, why: str):
        raise UserError(one_line(f"calibration file {self.path}: {field}: {why}"))

    def get(self, obj: dict, key: str, field: str):
        if not isinstance(obj, dict):
            parent = field.rpartition(".")[0] or "the file"
            self.fail(field, f"missing: {parent} is not a JSON object but {shown(obj)}")
        if key not in obj:
            self.fail(field, "missing")
        return obj[key]

    def calibrated(self, obj: dict, key: str, step: str):
        value = self.get(obj, key, key)
        if value is None:
            self.fail(key, f"not calibrated yet (run: deri calibrate --steps {step})")
        return value

    def number(self, value, field: str) -> float:
        if not checks.is_number(value):
            self.fail(field, f"expected a finite number, got {shown(value)}")
        return float(value)

    def ranged(self, value, field: str, unit: str = "", **bounds) -> float:
        try:
            return checks.in_range(field, value, unit, **bounds)
        except InvalidValue as exc:
            self.fail(field, exc.why)

    def whole(self, value, field: str, at_least: int, at_most: int) -> int:
        """A whole number in range (1920 or 1920.0: JSON writers differ)."""
        v = self.number(value, field)
        if v != int(v) or not at_least <= v <= at_most:
            self.fail(field, f"{shown(value)} is not a whole number in {at_least}..{at_most}")
        return int(v)

    def text(self, value, field: str, optional: bool = False) -> str | None:
        if value is None and optional:
            return None
        if not isinstance(value, str) or not value or len(value) > MAX_TEXT or not value.isprintable():
            self.fail(field, f"expected {'null or ' if optional else ''}a line of text of at most {MAX_TEXT} "
                             f"printable characters, got {shown(value)}")
        return value

    def vector(self, value, n: int, field: str) -> np.ndarray:
        if not isinstance(value, list) or len(value) != n:
            self.fail(field, f"expected a list of {n} numbers")
        return np.array([self.number(v, f"{field}[{i}]") for i, v in enumerate(value)])

    def transform(self, value, field: str) -> np.ndarray:
        if not isinstance(value, list) or len(value) != 4:
            self.fail(field, "expected a 4x4 matrix (a list of 4 rows)")
        T = np.array([self.vector(row, 4, f"{field}[{i}]") for i, row in enumerate(value)])
        if not np.all(np.abs(T) < 1e6):
            self.fail(field, "numbers of a million or more: not a rigid transform in metres")
        if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-9):
            self.fail(field, "the last row must be 0 0 0 1")
        R = T[:3, :3]
        deviation = float(np.abs(R.T @ R - np.eye(3)).max())
        if deviation > ORTHONORMAL_TOL or np.linalg.det(R) < 0:
            self.fail(field, f"the rotation is not orthonormal (largest deviation of R^T R from I: {deviation:.3g}"
                      f", det {np.linalg.det(R):.3f})")
        return T

    def hsv(self, value, field: str) -> HSVRange:
        hue = self.vector(self.get(value, "hue", f"{field}.hue"), 2, f"{field}.hue")
        sat = self.number(self.get(value, "sat_min", f"{field}.sat_min"), f"{field}.sat_min")
        val = self.number(self.get(value, "val_min", f"{field}.val_min"), f"{field}.val_min")
        for name, v in (("hue", hue[0]), ("hue", hue[1]), ("sat_min", sat), ("val_min", val)):
            if v != int(v):
                self.fail(f"{field}.{name}", f"expected whole numbers, got {shown(v)}")
        if not all(0 <= h <= 179 for h in hue):
            self.fail(f"{field}.hue", "hues are 0-179 (OpenCV's scale)")
        for name, v in (("sat_min", sat), ("val_min", val)):
            if not 0 <= v <= 255:
                self.fail(f"{field}.{name}", "must be 0-255")
        return HSVRange((int(hue[0]), int(hue[1])), int(sat), int(val))


    def intrinsics(self, intr) -> dict[str, float]:
        """The pinhole intrinsics of a real camera: a positive image size, focal lengths with a field of
        view in FOV_DEG, the principal point inside the image."""
        f = "camera.intrinsics"
        width = self.whole(self.get(intr, "width", f"{f}.width"), f"{f}.width", 1, MAX_IMAGE_PX)
        height = self.whole(self.get(intr, "height", f"{f}.height"), f"{f}.height", 1, MAX_IMAGE_PX)
        out: dict[str, float] = {"width": width, "height": height}
        for key, size in (("fx", width), ("fy", height)):
            focal = self.ranged(self.get(intr, key, f"{f}.{key}"), f"{f}.{key}", "px", above=0.0)
            fov = math.degrees(2 * math.atan(size / (2 * focal)))
            if not FOV_DEG[0] <= fov <= FOV_DEG[1]:
                self.fail(f"{f}.{key}", f"{focal:g} px over {size} px is a field of view of {fov:.3g} deg, outside "
                                        f"{FOV_DEG[0]:g}-{FOV_DEG[1]:g} deg: no real camera's")
            out[key] = focal
        for key, size in (("cx", width), ("cy", height)):
            out[key] = self.ranged(self.get(intr, key, f"{f}.{key}"), f"{f}.{key}", "px", at_least=0.0,
                                   at_most=float(size), ceiling="the image's size")
        return out


def load_calibration(path: Path) -> tuple[AgentCalibration, dict[str, Any]]:
    """The agent's calibration and the rest of the file (intrinsics, serial, host, residuals,
    ColourThresholds, Workspace and reach margin), or a UserError naming the first bad field."""
    path = Path(path)
    data = read_record(path)
    c = _Checker(path)
    for key in REQUIRED:
        c.get(data, key, key)
    if data["format"] != FORMAT:
        c.fail("format", f"expected {FORMAT!r}, got {data['format']!r}")
    if data["version"] != VERSION:
        c.fail("version", f"this deri reads version {VERSION}, the file is version {data['version']!r}")
    for key in ("agent", "created", "updated"):
        c.text(data[key], key)
    T_base_cam = c.transform(c.calibrated(data, "T_base_cam", "handeye"), "T_base_cam")
    camera_distance = float(np.linalg.norm(T_base_cam[:3, 3]))
    if camera_distance > MAX_CAMERA_DISTANCE_M:
        c.fail("T_base_cam", f"the camera is {camera_distance:g} m from the base, beyond "
                             f"{MAX_CAMERA_DISTANCE_M:g} m (a D455's depth range)")
    T_world_base = c.transform(c.calibrated(data, "T_world_base", "world"), "T_world_base")
    plane = c.vector(c.calibrated(data, "ground_plane", "ground"), 4, "ground_plane")
    if abs(np.linalg.norm(plane[:3]) - 1) > 1e-6 or plane[2] <= 0:
        c.fail("ground_plane", "the normal (first three numbers) must be a unit vector pointing up (z > 0)")
    if abs(plane[3]) > MAX_CAMERA_DISTANCE_M:
        c.fail("ground_plane", f"the floor is {abs(plane[3]):g} m from the base, beyond {MAX_CAMERA_DISTANCE_M:g} m")
    camera = c.calibrated(data, "camera", "camera")
    intrinsics = c.intrinsics(c.get(camera, "intrinsics", "camera.intrinsics"))
    depth_scale = c.ranged(c.get(camera, "depth_scale_m", "camera.depth_scale_m"), "camera.depth_scale_m", "m",
                           at_least=DEPTH_SCALE_M[0], at_most=DEPTH_SCALE_M[1], ceiling="any RealSense's depth unit")
    colours = c.calibrated(data, "colour_thresholds", "colours")
    thresholds = ColourThresholds(**{name: c.hsv(c.get(colours, name, f"colour_thresholds.{name}"),
                                                 f"colour_thresholds.{name}")
                                     for name in ("rope", "object", "indicator", "hand")})
    ws = c.calibrated(data, "workspace", "reach")
    lo = c.vector(c.get(ws, "box_min", "workspace.box_min"), 3, "workspace.box_min")
    hi = c.vector(c.get(ws, "box_max", "workspace.box_max"), 3, "workspace.box_max")
    if np.any(lo >= hi):
        c.fail("workspace.box_min", "must be below workspace.box_max on every axis")
    try:  # Workspace refuses a reach beyond the UR5e's, a negative minimum radius, a box below the floor
        workspace = Workspace(tuple(lo), tuple(hi),
                              c.number(c.get(ws, "reach", "workspace.reach"), "workspace.reach"),
                              c.number(c.get(ws, "min_radius", "workspace.min_radius"), "workspace.min_radius"),
                              tuple(c.vector(c.get(ws, "centre", "workspace.centre"), 3, "workspace.centre")))
    except InvalidValue as exc:
        c.fail(f"workspace.{exc.key}", exc.why)
    margin = c.ranged(c.get(ws, "reach_margin", "workspace.reach_margin"), "workspace.reach_margin", "m",
                      at_least=0.0)
    if margin >= workspace.reach:
        c.fail("workspace.reach_margin", f"{margin:g} m leaves nothing of the reach of {workspace.reach:g} m")
    handeye = c.calibrated(data, "handeye", "handeye")
    ground = c.calibrated(data, "ground", "ground")
    world = c.calibrated(data, "world", "world")
    if not isinstance(world, dict):
        c.fail("world", f"expected an object (how the base was placed in the world), got {shown(world)}")
    extras = {
        "agent": data["agent"], "created": data["created"], "updated": data["updated"],
        "robot_host": c.text(c.get(data["robot"], "host", "robot.host"), "robot.host", optional=True),
        "camera_serial": c.text(c.get(camera, "serial", "camera.serial"), "camera.serial", optional=True),
        "intrinsics": intrinsics, "depth_scale_m": depth_scale,
        "handeye_residual_mm": c.ranged(c.get(handeye, "residual_mm", "handeye.residual_mm"), "handeye.residual_mm",
                                        "mm", at_least=0.0),
        "handeye_residual_deg": c.ranged(c.get(handeye, "residual_deg", "handeye.residual_deg"),
                                         "handeye.residual_deg", "deg", at_least=0.0, at_most=180.0),
        "handeye_poses": c.whole(c.get(handeye, "n_poses", "handeye.n_poses"), "handeye.n_poses", 0, 100_000),
        "ground_rms_mm": c.ranged(c.get(ground, "rms_mm", "ground.rms_mm"), "ground.rms_mm", "mm", at_least=0.0),
        "world": world,
        "colour_thresholds": thresholds, "workspace": workspace, "reach_margin": margin,
        "glove": None if data.get("glove") is None else
        c.hsv(c.get(data["glove"], "range", "glove.range"), "glove.range"),  # None: the glove step has not run
    }
    return AgentCalibration(T_base_cam, T_world_base, plane), extras
