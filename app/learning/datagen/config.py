"""What a generated dataset is made from, and the seeds and splits derived from it.

A dataset is a sequence of shards; shard i depends only on the configuration below and i, never on
how many instances were asked for, which machine or worker made it, or in which order. So a run can
be resumed or extended (more --instances), split over machines (--shard I --num-shards K) and
merged, and the config hash tells which shard sets belong together.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from app.learning.datagen import actions as datagen_actions, scene as datagen_scene
from app.perception.maps import MapConfig
from app.perception.segmentation import ColourThresholds
from app.core.settings import Settings

FORMAT = 1
# The D455's own 848 x 480. Half of it gave the same d, s and r maps (labels 99.9% equal, reach IoU
# 0.97) for 40% less camera and perception time, but the box it perceives 3-4 m away was off by 33 mm
# (median; 81 mm 90th percentile) against 5 mm at full size: the indicator gets too few pixels there,
# and that position is the label (benchmarks/datagen_speed.py --compare-resolution).
IMAGE_SIZE = (848, 480)
SPLIT_TENTHS = (8, 1, 1)  # train, validation, test
# The primitive each instance executes: "igp" grasps the rope, pulls and lets go (the paper's data,
# Section III-G); "held" starts each scene with the rope's end in the gripper and only pulls it
# (DeRi-Bot's primitive, app/learning/datagen/held_scene.py), for PPN and DPN only: nothing is grasped.
PRIMITIVES = ("igp", "held")


@dataclass(frozen=True)
class GenerationConfig:
    seed: int = 0
    shard_size: int = 100
    actions_per_scene: int = 5
    image_size: tuple[int, int] = IMAGE_SIZE  # (width, height) the camera renders
    map_config: MapConfig = field(default_factory=MapConfig)
    # The scene settles by watching velocities (datagen_scene.SimAgent.settle), not by a fixed wait.
    settings: Settings = field(default_factory=lambda: replace(Settings(), settle_time=0.0))
    thresholds: ColourThresholds = field(default_factory=ColourThresholds)
    second_rope_scenes: float = 0.0  # fraction of scenes with a second agent's rope on the box (datagen_scene)
    # s shows the second rope too (for a DPN that sees every rope); by default it is cut out, as the policy does
    keep_other_rope: bool = False
    primitive: str = "igp"  # one of PRIMITIVES

    def describe(self) -> dict:
        """Everything the shards' contents depend on, as plain JSON values. The second-rope options
        enter only when set, and the primitive only when it is not IGP: datasets made before they
        existed keep their hash."""
        second_rope = {"second_rope_scenes": self.second_rope_scenes} if self.second_rope_scenes else {}
        if self.keep_other_rope:
            second_rope["keep_other_rope"] = True
        primitive = {"primitive": self.primitive} if self.primitive != "igp" else {}
        return {
            "format": FORMAT,
            **primitive,
            "seed": self.seed,
            "shard_size": self.shard_size,
            "actions_per_scene": self.actions_per_scene,
            "image_size": list(self.image_size),
            "map_config": asdict(self.map_config),
            "settings": asdict(self.settings),
            "thresholds": asdict(self.thresholds),
            "scene": {"box_distance_range": list(datagen_scene.BOX_DISTANCE_RANGE),
                      "slack_scenes": datagen_scene.SLACK_SCENES, "slack_range": list(datagen_scene.SLACK_RANGE),
                      "min_slack": datagen_scene.MIN_SLACK, **second_rope},
            "sampler": {"tension_fraction": datagen_actions.TENSION_FRACTION,
                        "min_away_m": datagen_actions.MIN_AWAY_M,
                        "pull_height_range": list(datagen_actions.PULL_HEIGHT_RANGE)},
        }

    def hash(self) -> str:
        text = json.dumps(self.describe(), sort_keys=True, default=list)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    def shard_count(self, instances: int) -> int:
        return -(-instances // self.shard_size)

    def shard_instances(self, index: int, instances: int) -> int:
        """How many instances shard `index` holds in a dataset of `instances` (the last may be short)."""
        return max(0, min(self.shard_size, instances - index * self.shard_size))


def shard_seed(seed: int, index: int) -> int:
    """The seed of one shard: independent streams per (dataset seed, shard index)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint64)[0] >> 1)


def split_of(instance_id: int) -> int:
    """0 train, 1 validation, 2 test, from an instance id by a fixed hash (8:1:1).

    Called with the id of a scene's first instance for the whole scene: the instances of one scene
    share its rope, box and look, and consecutive ones share frames, so a scene never straddles splits.
    """
    digest = hashlib.blake2b(int(instance_id).to_bytes(8, "little"), digest_size=8).digest()
    tenth = int.from_bytes(digest, "little") % 10
    train, validation, _ = SPLIT_TENTHS
    return 0 if tenth < train else 1 if tenth < train + validation else 2
