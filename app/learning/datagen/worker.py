"""Making one shard: scenes one after another, a few random IGP actions in each, every action one instance
(or, for the held primitive, DeRi-Bot's pulls of a rope end held from the start: held_scene.py).

Several actions per scene (GenerationConfig.actions_per_scene, default 5) before a reset: a reset
costs a new MuJoCo model, renderer and settled rope (about 0.3 s of CPU, half an instance), and later
actions start from the rumpled rope and nearer box that earlier pulls leave, which is what the policy
sees mid-episode; more than a handful would bring most boxes close to the arm, and the paper asks
for frequent resets.
A scene ends early when the arm reaches no rope, or the box leaves the camera's view.

The after-frame of one action is the before-frame of the next, so each instance costs one render.
"""

from __future__ import annotations

import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from app.learning.datagen.actions import sample_action
from app.learning.datagen.config import GenerationConfig, shard_seed, split_of
from app.learning.datagen.scene import SimAgent, build_scene
from app.learning.datagen.store import SPLIT_NAMES, write_shard
from app.core.frames import Frame
from app.hardware.motion_guard import PoseRefused
from app.control.igp import execute_igp, retreat
from app.perception.maps import AgentMaps, make_maps, own_rope_only
from app.perception.segmentation import segment
from app.perception.state import box_position
from app.policy.base import IGPAction

MOVED_M = 0.05  # a true box displacement above this counts as "moved" in the statistics
MAX_EMPTY_SCENES = 200  # scenes in a row without an instance: something is wrong with the world


@dataclass
class Look:
    frame: Frame
    labels_full: np.ndarray
    box_base: np.ndarray | None  # perceived indicator (box top centre), base frame
    maps: AgentMaps | None  # None when the box is not seen


def look(agent: SimAgent, config: GenerationConfig) -> Look:
    frame = agent.camera.read()
    labels = segment(frame, config.thresholds, agent.calibration)  # as perceive() does it, once
    box, _ = box_position(frame, labels, agent.calibration)
    maps = None
    if box is not None:  # the target is filled in by the reader, in hindsight: here only d, s, r count
        maps = make_maps(frame, labels, agent.calibration, box, box[:2], config.map_config)
        # s as the policy makes it: without the other agent's rope (unless the config keeps it)
        if agent.world.n_agents > 1 and not config.keep_other_rope:
            maps = replace(maps, labels=own_rope_only(maps.labels, maps.reach))
    return Look(frame, labels, box, maps)


class Instances:
    """The instances of one shard, column by column (the npz keys of store.SHARD_KEYS)."""

    def __init__(self):
        self.columns: dict[str, list] = {}

    def __len__(self) -> int:
        return len(self.columns.get("instance_id", []))

    def add(self, **values) -> None:
        for key, value in values.items():
            self.columns.setdefault(key, []).append(value)

    def arrays(self, config: GenerationConfig) -> dict[str, np.ndarray]:
        c, w = self.columns, config.map_config.size
        vec = lambda key: np.array(c.get(key, []), dtype=np.float32).reshape(-1, 3)  # noqa: E731
        return {
            "depth": np.array(c.get("depth", []), dtype=np.float16).reshape(-1, w, w),
            "labels": np.array(c.get("labels", []), dtype=np.uint8).reshape(-1, w, w),
            "reach": np.array(c.get("reach", []), dtype=np.uint8).reshape(-1, w, w),
            **{key: vec(key) for key in ("box_before", "box_after", "box_before_true", "box_after_true",
                                         "grasp_base", "pull_base")},
            "grasp_pixel": np.array(c.get("grasp_pixel", []), dtype=np.int16).reshape(-1, 2),
            "grasped": np.array(c.get("grasped", []), dtype=bool),
            "split": np.array(c.get("split", []), dtype=np.uint8),
            "instance_id": np.array(c.get("instance_id", []), dtype=np.int64),
            "srpm_window_m": np.array(config.map_config.srpm_window_m, dtype=np.float64),
            "map_size": np.array(w, dtype=np.int64),
        }


@contextmanager
def scene_ending(agent: SimAgent, stats: Counter):
    """Around one scene's actions: a diverged simulation ends the scene (counted, the instances before it
    kept), and however it ends its simulated time is counted and its world closed."""
    from sim_fakes.world import SimulationDiverged

    try:
        yield
    except SimulationDiverged:
        stats["diverged"] += 1
    finally:
        stats["sim_seconds"] += agent.world.time
        agent.close()


def keep_outcome(agent: SimAgent, config: GenerationConfig, out: Instances, before: Look, true_before: np.ndarray,
                 grasp_base, pull_base, grasp_pixel, grasped: bool, split: int, first_id: int,
                 stats: Counter) -> Look | None:
    """After an executed action: let the world settle, look again and keep the instance (the maps before,
    the action, the box after). None when the box has left the view: no label, and the scene ends."""
    agent.settle()
    after = look(agent, config)
    if after.box_base is None:
        stats["box left the view"] += 1
        return None
    true_after = agent.box_indicator_true()
    out.add(depth=before.maps.depth, labels=before.maps.labels, reach=before.maps.reach,
            box_before=before.box_base, box_after=after.box_base, box_before_true=true_before,
            box_after_true=true_after, grasp_base=grasp_base, pull_base=pull_base,
            grasp_pixel=grasp_pixel, grasped=grasped, split=split, instance_id=first_id + len(out))
    stats["grasped"] += int(grasped)
    stats["moved"] += int(np.linalg.norm((true_after - true_before)[:2]) > MOVED_M)
    return after


def run_scene(config: GenerationConfig, scene_seed: int, actions: int, first_id: int, out: Instances,
              stats: Counter, on_instance: Callable[[], None]) -> None:
    """Up to `actions` instances from one freshly drawn scene, appended to `out`."""
    settings, size = config.settings, config.map_config.size
    rng = np.random.default_rng([scene_seed, 1])
    agent = build_scene(scene_seed, settings, config.image_size, second_rope_scenes=config.second_rope_scenes)
    stats["scenes"] += 1
    stats["second-rope scenes"] += int(agent.world.n_agents > 1)
    split = split_of(first_id + len(out))
    with scene_ending(agent, stats):
        before = look(agent, config)
        for _ in range(actions):
            if before.maps is None:
                stats["box not seen"] += 1
                break
            action = sample_action(rng, before.maps.reach, before.labels_full, before.frame.intrinsics,
                                   agent.calibration, before.box_base, settings, size)
            if action is None:
                stats["no reachable rope or pull"] += 1
                break
            true_before = agent.box_indicator_true()
            try:
                grasped = execute_igp(agent.arm, agent.gripper, agent.clock,
                                      IGPAction(0, action.grasp_base, (action.pull_base,)), settings).grasped
            except PoseRefused:  # no tool-down joint solution: the arm refused before moving there
                stats["refused by the arm"] += 1
                agent.gripper.open()
                retreat(agent.arm, settings)
                agent.settle()
                before = look(agent, config)
                continue
            after = keep_outcome(agent, config, out, before, true_before, action.grasp_base, action.pull_base,
                                 action.grasp_pixel, grasped, split, first_id, stats)
            if after is None:
                break
            on_instance()
            before = after


def generate_shard(config: GenerationConfig, index: int, instances: int, folder: Path,
                   on_instance: Callable[[], None] = lambda: None) -> dict:
    """Make shard `index` with `instances` instances and write it; its manifest entry, counts and stats."""
    from app.learning.datagen.held_scene import run_held_scene  # it builds on this module

    scene = run_held_scene if config.primitive == "held" else run_scene
    cpu_start = time.process_time()
    seed = shard_seed(config.seed, index)
    rng = np.random.default_rng(seed)
    out, stats = Instances(), Counter()
    first_id = index * config.shard_size
    empty = 0
    while len(out) < instances:
        before = len(out)
        scene(config, int(rng.integers(2**62)), min(config.actions_per_scene, instances - len(out)), first_id,
                  out, stats, on_instance)
        empty = 0 if len(out) > before else empty + 1
        if empty >= MAX_EMPTY_SCENES:
            raise RuntimeError(f"shard {index}: {empty} scenes in a row gave no instance ({dict(stats)})")
    arrays = out.arrays(config)
    name, sha = write_shard(folder, index, arrays)
    counts = {name_: int(np.sum(arrays["split"] == k)) for k, name_ in enumerate(SPLIT_NAMES)}
    entry = {"file": name, "index": index, "seed": seed, "instances": instances, "sha256": sha}
    stats["sim_seconds"] = round(float(stats["sim_seconds"]), 1)
    stats["cpu_seconds"] = round(time.process_time() - cpu_start, 1)  # render threads included
    return {"entry": entry, "counts": counts, "stats": dict(stats)}
