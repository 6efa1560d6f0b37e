"""One held-primitive scene: DeRi-Bot's data (Wang & Qureshi 2023), the rope's end in the gripper from the start.

The scene is drawn as IGP's are (app/learning/datagen/scene.py); then the arm takes the rope's free
end as the goal-reaching episodes of `deri-bot` start (sim_fakes/held_rope.py) and keeps it: every
action is a pull of the held end (app/control/primitives.py execute_held_pull), drawn the way IGP's
pulls are (actions.sample_pull, from the held end instead of a grasp), and the next one starts
where the last ended. The records are IGP's (store.SHARD_KEYS): `grasp_base` is where the pull
started (the held end) and `grasp_pixel` the held end as the policy draws it into s
(app/policy/held_end.py); `grasped` is whether the gripper still held the rope after the pull.
There is no grasp to choose, so GPN has nothing to learn here (the manifest's config says
"primitive": "held", and `deri train gpn` refuses such data).
"""

from __future__ import annotations

from collections import Counter
from typing import Callable

import numpy as np

from app.control.primitives import execute_held_pull
from app.hardware.motion_guard import PoseRefused
from app.learning.datagen.actions import sample_pull
from app.learning.datagen.config import GenerationConfig, split_of
from app.learning.datagen.scene import SimAgent, build_scene
from app.learning.datagen.worker import Instances, keep_outcome, look, scene_ending
from app.policy.base import IGPAction
from app.policy.held_end import held_end_pixel


def take_rope_end(agent: SimAgent, config: GenerationConfig) -> bool:
    """The arm takes its rope's free end and lifts it to the pull height, as a `deri-bot` episode
    starts; False when it cannot (the gripper closed on nothing, or the arm refused the pose)."""
    from sim_fakes.held_rope import RopeEndNotHeld, hold_rope_ends

    try:
        hold_rope_ends(agent.world, [agent], config.settings)
    except (RopeEndNotHeld, PoseRefused):
        return False
    agent.settle()
    return agent.gripper.is_grasping()


def run_held_scene(config: GenerationConfig, scene_seed: int, actions: int, first_id: int, out: Instances, stats: Counter,
                   on_instance: Callable[[], None]) -> None:
    """Up to `actions` held pulls from one freshly drawn scene, appended to `out`."""
    settings, size = config.settings, config.map_config.size
    rng = np.random.default_rng([scene_seed, 1])
    agent = build_scene(scene_seed, settings, config.image_size, second_rope_scenes=config.second_rope_scenes)
    stats["scenes"] += 1
    split = split_of(first_id + len(out))
    with scene_ending(agent, stats):
        if not take_rope_end(agent, config):
            stats["rope end not taken"] += 1
            return
        before = look(agent, config)
        for _ in range(actions):
            if before.maps is None:
                stats["box not seen"] += 1
                break
            start = agent.arm.tcp_pose()[:3, 3].copy()
            pixel = held_end_pixel(start, before.frame.intrinsics, agent.calibration, before.maps.labels, size)
            if pixel is None:  # out of view, and no rope in s to stand in for it
                stats["held end not in s"] += 1
                break
            pull = sample_pull(rng, start, before.box_base, settings, held=True)
            if pull is None:  # typically: the end already lies where no pull takes it further from the box
                stats["no pull"] += 1
                break
            true_before = agent.box_indicator_true()
            try:
                held = execute_held_pull(agent.arm, agent.gripper, agent.clock, IGPAction(0, None, (pull,)),
                                         settings).grasped
            except PoseRefused:  # no tool-down joint solution on the way: the rope stays where the arm stopped
                stats["refused by the arm"] += 1
                break
            after = keep_outcome(agent, config, out, before, true_before, start, pull,
                                 np.asarray(pixel, dtype=np.int16), held, split, first_id, stats)
            if after is None:
                break
            on_instance()
            if not held:  # the end slipped out: the scene's premise is gone
                stats["rope end lost"] += 1
                break
            before = after
