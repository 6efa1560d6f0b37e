"""HSV + depth segmentation against the renderer's ground truth, on randomised looks and hard cases."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from app.cli.perception import iou
from app.core.frames import Frame
from app.perception.segmentation import (
    INDICATOR,
    OBJECT,
    ROPE,
    ColourThresholds,
    NoDepthData,
    segment,
)
from app.perception.state import box_position, perceive
from sim_fakes.appearance import PLAIN, draw_appearance
from sim_fakes.ground_truth import random_scene

THRESHOLDS = ColourThresholds()


def scores(scene, calibrated: bool = True) -> dict:
    """Pooled IoU per label over the scene's cameras, and the worst box position error."""
    predicted, truth, errors = [], [], []
    for view in scene.views:
        labels = segment(view.frame, THRESHOLDS, view.calibration if calibrated else None)
        box, _ = box_position(view.frame, labels, view.calibration)
        errors.append(np.inf if box is None else float(np.linalg.norm(box - view.indicator_base)))
        predicted.append(labels)
        truth.append(view.labels)
    p, t = np.concatenate(predicted), np.concatenate(truth)
    return {"rope": iou(p, t, ROPE), "object": iou(p, t, OBJECT), "indicator": iou(p, t, INDICATOR),
            "error": max(errors)}


@pytest.mark.parametrize("seed", [1, 2, 5])
def test_random_looks_segment_like_the_ground_truth(seed, settings):
    scene = random_scene(seed, settings)
    assert scene.appearance != PLAIN
    s = scores(scene)
    assert s["rope"] > 0.85 and s["object"] > 0.85 and s["indicator"] > 0.7, s
    assert s["error"] < 0.03, s


def test_a_dark_scene(settings):
    dark = dataclasses.replace(PLAIN, light_diffuse=0.2, headlight_ambient=0.05, headlight_diffuse=0.1)
    scene = random_scene(7, settings, appearance=dark)
    assert np.mean([v.frame.rgb.mean() for v in scene.views]) < 60  # it really is dark
    s = scores(scene)
    # the dark rope's IoU is about 0.85 (0.849 once the ropes drew their own physics and contacts): its
    # shaded underside is lost first; a segmentation that loses the dark rope scores far below 0.8
    assert s["rope"] > 0.8 and s["object"] > 0.85 and s["indicator"] > 0.7, s


def test_a_shadowed_scene(settings):
    low_sun = dataclasses.replace(PLAIN, shadows=True, light_direction=(0.8, 0.3, -0.5), light_diffuse=0.9,
                                  headlight_diffuse=0.15)
    scene = random_scene(8, settings, appearance=low_sun)
    lit = random_scene(8, settings, appearance=dataclasses.replace(low_sun, shadows=False))
    # Shadows darken some pixels of the same scene (same seed, same layout).
    darker = lit.views[0].frame.rgb.astype(int).sum(axis=2) - scene.views[0].frame.rgb.astype(int).sum(axis=2)
    assert np.count_nonzero(darker > 60) > 500
    s = scores(scene)
    assert s["rope"] > 0.85 and s["object"] > 0.85 and s["indicator"] > 0.7, s


def test_depth_holes_and_noise(settings):
    holey = dataclasses.replace(PLAIN, hole_fraction=0.08, hole_patches=25, depth_noise_scale=1.6)
    scene = random_scene(9, settings, appearance=holey)
    assert np.mean([np.mean(v.frame.depth_m == 0) for v in scene.views]) > 0.08
    s = scores(scene)
    assert s["rope"] > 0.85 and s["object"] > 0.85 and s["indicator"] > 0.7, s
    assert s["error"] < 0.03, s


def test_depth_rejects_a_floor_in_the_box_colour(settings):
    """A greenish checker floor falls inside the box's colour range; depth keeps it out."""
    green_floor = dataclasses.replace(PLAIN, floor_rgb1=(0.40, 0.52, 0.40), floor_rgb2=(0.30, 0.42, 0.30),
                                      floor_repeat=10.0)
    scene = random_scene(4, settings, appearance=green_floor)
    colour_only, with_depth = scores(scene, calibrated=False), scores(scene)
    assert colour_only["object"] < 0.2  # colour alone takes the floor for the box
    assert with_depth["object"] > 0.8, with_depth


def test_ground_truth_labels_and_indicator_position(settings):
    scene = random_scene(3, settings)
    for view in scene.views:
        assert {ROPE, OBJECT, INDICATOR} <= set(np.unique(view.labels))
        # The indicator's top is on the box: above the floor by a box height (0.05-0.10 m) plus 4 mm.
        assert 0.05 < view.indicator_base[2] < 0.11


def test_appearance_is_drawn_per_seed():
    assert draw_appearance(3) == draw_appearance(3)
    assert draw_appearance(3) != draw_appearance(4)
    looks = [draw_appearance(s) for s in range(40)]
    assert {a.floor_texture for a in looks} == {"checker", "gradient", "flat"}
    assert any(a.shadows for a in looks) and not all(a.shadows for a in looks)


def test_an_all_holes_frame_is_an_error_not_nan(settings):
    scene = random_scene(1, settings, appearance=PLAIN)
    view = scene.views[0]
    blind = Frame(view.frame.rgb, np.zeros_like(view.frame.depth_m), view.frame.intrinsics, 0.0)
    with pytest.raises(NoDepthData, match="no valid pixel"):
        segment(blind, THRESHOLDS, view.calibration)
    with pytest.raises(NoDepthData):
        perceive(blind, view.calibration, THRESHOLDS)
    # Without a calibration the colour-only path (the human monitor's) still works.
    assert segment(blind, THRESHOLDS).shape == blind.depth_m.shape


def test_iou_counts_every_truth_pixel_but_forgives_the_outer_ring():
    truth = np.zeros((20, 20), dtype=np.uint8)
    truth[5:10, 5:10] = OBJECT
    grown = np.zeros_like(truth)
    grown[4:11, 4:11] = OBJECT  # one pixel too big all round
    assert iou(grown, truth, OBJECT) == 1.0
    assert iou(grown, truth, OBJECT, strict=True) == pytest.approx(25 / 49)
    shrunk = np.zeros_like(truth)
    shrunk[6:9, 6:9] = OBJECT  # every missed truth pixel counts
    assert iou(shrunk, truth, OBJECT) == pytest.approx(9 / 25)
    assert np.isnan(iou(truth, truth, INDICATOR))  # neither has it: left out of the mean


def deri(*args):
    env = dict(os.environ)
    return subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", *args],
                          check=False, capture_output=True, text=True, env=env, timeout=300)


def test_perception_eval_writes_its_report(tmp_path):
    result = deri("perception-eval", "--fake", "--scenes", "1", "--seed", "11", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "perception.json").read_text())
    for key in ("iou_rope", "iou_object", "iou_indicator", "indicator_error_m_median"):
        assert key in report
    for key in ("iou_rope", "iou_object", "iou_indicator"):
        assert 0.5 < report[key] <= 1.0
    assert len(report["per_scene"]) == 1
    assert (tmp_path / "worst_scene.png").stat().st_size > 10_000
    assert (tmp_path / "perception.png").stat().st_size > 10_000


def test_perception_eval_needs_the_fake_world(tmp_path):
    result = deri("perception-eval", "--scenes", "1", "--out", str(tmp_path))
    assert result.returncode == 1
    assert result.stderr.strip().count("\n") == 0 and "--fake" in result.stderr
