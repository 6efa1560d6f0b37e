"""`deri perception-eval --fake`: segmentation and the box position against the simulator's truth.

How IoU is counted: every ground-truth pixel counts, at every range, however few pixels the object
covers there (a 16 mm rope at 4 m is one or two pixels wide, the indicator a dozen pixels). Predicted
pixels in the one-pixel ring just outside a ground-truth region are not counted against the
prediction: the renderer's anti-aliased outline pixels are mixtures that neither label owns. The
`*_strict` figures count every pixel both ways. A scene's IoU pools all its cameras' pixels; a label
that neither the truth nor the prediction has in a scene is left out of that scene's mean.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import typer
from rich.progress import track
from rich.table import Table

from app.core.errors import UserError
from app.perception.segmentation import (
    INDICATOR,
    OBJECT,
    ROPE,
    ColourThresholds,
    segment,
)
from app.perception.state import box_position
from app.core.settings import Settings

from app.cli.common import console, default_out

LABELS = {"rope": ROPE, "object": OBJECT, "indicator": INDICATOR}
GOALS = {"iou_rope": 0.90, "iou_object": 0.95, "iou_indicator": 0.85}
ERROR_GOAL_M, ERROR_RANGE_M = 0.01, 3.0  # box position error median, for boxes this near the camera
OVERLAY = np.array([[0, 0, 0], [255, 140, 0], [0, 220, 60], [255, 0, 255]], dtype=np.uint8)
RING = np.ones((3, 3), np.uint8)
ZOOM = 4


def iou(predicted: np.ndarray, truth: np.ndarray, label: int, strict: bool = False) -> float:
    """Intersection over union of one label; NaN when neither has it."""
    p, t = predicted == label, truth == label
    if not strict:
        p &= ~(cv2.dilate(t.view(np.uint8), RING).view(bool) & ~t)
    union = int(np.count_nonzero(p | t))
    return float(np.count_nonzero(p & t)) / union if union else float("nan")


@dataclass
class ViewResult:
    scene_seed: int
    agent: int
    range_m: float  # camera to the true indicator
    error_m: float  # inf when the box was not found


def perception_eval(
    fake: bool = typer.Option(False, "--fake", help="Render the scenes in the MuJoCo stand-in world."),
    scenes: int = typer.Option(50, "--scenes", min=1, help="Number of random scenes."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the first scene; scene i uses seed+i."),
    out: Path = typer.Option(default_out("perception"), "--out", help="Folder for perception.json and the PNGs."),
) -> None:
    """Segmentation IoU and box position error on random scenes against the renderer's ground truth."""
    if not fake:
        raise UserError("perception-eval needs --fake: the ground truth comes from the simulator's renderer")
    from app.cli.common import prepare_out
    from app.rig.devices import simulated

    random_scene = simulated("perception-scene")

    out = prepare_out(out)
    thresholds, settings = ColourThresholds(), Settings()
    per_scene, views, worst = [], [], None
    for i in track(range(scenes), description="rendering and segmenting scenes", console=console):
        scene = random_scene(seed + i, settings)
        predicted, truth = [], []
        for view in scene.views:
            labels = segment(view.frame, thresholds, view.calibration)
            box, _ = box_position(view.frame, labels, view.calibration)
            error = float(np.linalg.norm(box - view.indicator_base)) if box is not None else float("inf")
            views.append(ViewResult(scene.seed, view.agent, view.indicator_range_m, error))
            predicted.append(labels)
            truth.append(view.labels)
        p, t = np.concatenate(predicted), np.concatenate(truth)
        row = {"seed": scene.seed, "cameras": len(scene.views), "dragged": scene.dragged,
               "shadows": scene.appearance.shadows, "floor": scene.appearance.floor_texture,
               "light": round(scene.appearance.light_diffuse, 3)}
        for name, label in LABELS.items():
            row[f"iou_{name}"] = _or_none(iou(p, t, label))
            row[f"iou_{name}_strict"] = _or_none(iou(p, t, label, strict=True))
        per_scene.append(row)
        score = _nan_mean([row[f"iou_{n}"] for n in LABELS])
        if score is not None and (worst is None or score < worst[0]):
            worst = (score, scene, predicted)
    report = _summary(per_scene, views, scenes, seed)
    (out / "perception.json").write_text(json.dumps(report, indent=2, allow_nan=False))
    _plot_scenes(per_scene, views, out / "perception.png")
    if worst is not None:
        _plot_worst(worst[1], worst[2], out / "worst_scene.png")
    _print_table(report)
    console.print(f"wrote {out / 'perception.json'}, {out / 'perception.png'}, {out / 'worst_scene.png'}")


def _summary(per_scene: list[dict], views: list[ViewResult], scenes: int, seed: int) -> dict:
    errors = np.array([v.error_m for v in views])
    ranges = np.array([v.range_m for v in views])
    near = ranges <= ERROR_RANGE_M
    report = {"scenes": scenes, "seed": seed, "cameras": len(views)}
    for name in LABELS:
        for suffix in ("", "_strict"):
            report[f"iou_{name}{suffix}"] = _nan_mean([r[f"iou_{name}{suffix}"] for r in per_scene])
    report.update({
        "indicator_error_m_median": float(np.median(errors[near])) if near.any() else None,
        "indicator_error_m_p90": float(np.percentile(errors[near], 90)) if near.any() else None,
        "indicator_error_range_m": ERROR_RANGE_M,
        "indicator_cameras_within_range": int(near.sum()),
        "indicator_error_m_median_all_ranges": float(np.median(errors)),
        "indicator_not_found": int(np.count_nonzero(~np.isfinite(errors))),
        "goals": {**GOALS, "indicator_error_m_median": ERROR_GOAL_M},
        "iou_rule": __doc__.split("How IoU is counted: ")[1].strip().replace("\n", " "),
        "per_scene": per_scene,
        "per_camera": [v.__dict__ for v in views],
    })
    return report


def _nan_mean(values: list[float | None]) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None


def _or_none(value: float) -> float | None:
    """JSON has no NaN: a label neither the truth nor the prediction has is null."""
    return None if math.isnan(value) else value


def _or_nan(value: float | None) -> float:
    return float("nan") if value is None else value


def _print_table(report: dict) -> None:
    table = Table(title=f"perception on {report['scenes']} random scenes ({report['cameras']} cameras)")
    for col in ("measure", "value", "strict", "goal", "met"):
        table.add_column(col, justify="right")
    for key, goal in GOALS.items():
        value = report[key]
        table.add_row(key, _fmt(value), _fmt(report[f"{key}_strict"]), f">= {goal:.2f}",
                      "yes" if value is not None and value >= goal else "no")
    err = report["indicator_error_m_median"]
    met = "yes" if err is not None and err <= ERROR_GOAL_M else "no"
    table.add_row(f"box error median (<= {ERROR_RANGE_M:.0f} m, {report['indicator_cameras_within_range']} cams)",
                  _fmt(err, 4), "", f"<= {ERROR_GOAL_M:.2f} m", met)
    table.add_row("box error median (all ranges)", _fmt(report["indicator_error_m_median_all_ranges"], 4), "", "", "")
    table.add_row("box not found (cameras)", str(report["indicator_not_found"]), "", "", "")
    console.print(table)


def _fmt(value, digits: int = 3) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def _plot_scenes(per_scene: list[dict], views: list[ViewResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_iou, ax_err) = plt.subplots(1, 2, figsize=(13, 4.5))
    seeds = [r["seed"] for r in per_scene]
    for offset, (name, colour) in zip((-0.27, 0, 0.27), (("rope", "darkorange"), ("object", "green"),
                                                          ("indicator", "magenta"))):
        ax_iou.bar(np.arange(len(seeds)) + offset, [_or_nan(r[f"iou_{name}"]) for r in per_scene], width=0.27,
                   color=colour, label=f"{name} (goal {GOALS['iou_' + name]:.2f})")
    ax_iou.set_xticks(np.arange(len(seeds)), [str(s) for s in seeds], fontsize=6, rotation=90)
    ax_iou.set_ylim(0, 1.02)
    ax_iou.set_xlabel("scene seed")
    ax_iou.set_ylabel("IoU")
    ax_iou.legend(fontsize=8, loc="lower left")
    ranges = np.array([v.range_m for v in views])
    errors = np.array([v.error_m for v in views])
    found = np.isfinite(errors)
    ax_err.scatter(ranges[found], 1000 * errors[found], s=12)
    ax_err.axhline(1000 * ERROR_GOAL_M, color="red", linestyle=":", label="goal median at <= 3 m")
    ax_err.axvline(ERROR_RANGE_M, color="grey", linestyle=":")
    ax_err.set_xlabel("camera to indicator (m)")
    ax_err.set_ylabel("box position error (mm)")
    ax_err.set_yscale("log")
    ax_err.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_worst(scene, predicted: list[np.ndarray], path: Path) -> None:
    """Per camera: the frame, the truth overlaid, the segmentation overlaid; below them the same
    around the box, four times enlarged (at 3-4 m the box is a few dozen pixels)."""
    rows = []
    for view, labels in zip(scene.views, predicted):
        rgb = view.frame.rgb
        rows.append(np.hstack([rgb, _overlay(rgb, view.labels), _overlay(rgb, labels)]))
        window = _box_window(view.labels, rgb.shape[:2])
        zoom = [cv2.resize(img[window], (rgb.shape[1], rgb.shape[0]), interpolation=cv2.INTER_NEAREST)
                for img in (rgb, _overlay(rgb, view.labels), _overlay(rgb, labels))]
        rows.append(np.hstack(zoom))
    image = np.vstack(rows)
    width = scene.views[0].frame.rgb.shape[1]
    for k, text in enumerate((f"frame (scene {scene.seed})", "truth", "segmentation")):
        cv2.putText(image, text, (10 + k * width, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    cv2.imwrite(str(path), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))


def _box_window(truth: np.ndarray, shape: tuple[int, int]) -> tuple[slice, slice]:
    """A quarter-size window (rows, columns) centred on the box, inside the image."""
    height, width = shape[0] // ZOOM, shape[1] // ZOOM
    v, u = np.nonzero(truth >= OBJECT)
    cv_, cu = (int(v.mean()), int(u.mean())) if len(v) else (shape[0] // 2, shape[1] // 2)
    top = int(np.clip(cv_ - height // 2, 0, shape[0] - height))
    left = int(np.clip(cu - width // 2, 0, shape[1] - width))
    return slice(top, top + height), slice(left, left + width)


def _overlay(rgb: np.ndarray, labels: np.ndarray) -> np.ndarray:
    out = rgb.copy()
    mask = labels > 0
    out[mask] = (0.3 * rgb[mask] + 0.7 * OVERLAY[labels[mask]]).astype(np.uint8)
    return out
