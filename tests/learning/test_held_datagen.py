"""DeRi-Bot's own data and nets: `deri datagen --primitive held` in the real MuJoCo world (each scene
starts with the rope's end in the gripper and only pulls it), PPN and DPN trained on it, and the
`deri-bot` method that decides with them and refuses without them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rich.console import Console

from app.core.errors import UserError
from app.learning.datagen.config import GenerationConfig
from app.learning.datagen.generate import generate
from app.learning.datagen.store import read_manifest, read_shard_arrays
from app.learning.dataset import open_dataset
from app.learning.training import TrainOptions, run_training
from app.policy.nets.checkpoints import save_untrained_models

DERI = [sys.executable, "-c", "from app.cli.main import main; main()"]
QUIET = Console(quiet=True)
# Two pulls a scene: enough scenes for a validation split in 16 instances (split_of is per scene).
HELD = GenerationConfig(seed=11, shard_size=8, actions_per_scene=2, primitive="held")


def _deri(*args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "1"}
    return subprocess.run([*DERI, *args], capture_output=True, text=True, env=env, timeout=300)


def _one_line(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 1, result.stdout + result.stderr
    assert "Traceback" not in result.stdout + result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    return lines[0]


@pytest.fixture(scope="module")
def held_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("held") / "data"
    generate(out, 16, HELD, console=QUIET)
    return out


def test_a_held_scene_starts_with_the_rope_end_in_the_gripper(settings):
    from app.learning.datagen.held_scene import take_rope_end
    from app.learning.datagen.scene import build_scene

    config = HELD
    agent = build_scene(5, config.settings, config.image_size)  # (in about 1 scene of 14 the gripper misses the end)
    try:
        assert not agent.gripper.is_grasping()
        assert take_rope_end(agent, config)
        world = agent.world
        tcp = agent.arm.tcp_pose()[:3, 3]
        tcp_world = (world.T_world_base[0] @ np.append(tcp, 1.0))[:3]
        # the world's own rope: its last point is in the closed gripper, lifted to the pull height
        assert agent.gripper.is_grasping()
        assert np.linalg.norm(world.rope_points(0)[-1] - tcp_world) < 0.03
        assert tcp[2] == pytest.approx(config.settings.pull_height, abs=0.01)
    finally:
        agent.close()


def test_held_shards_chain_their_pulls_and_load_in_the_dataset(held_data):
    manifest = read_manifest(held_data)
    assert manifest["config"]["primitive"] == "held"
    # the primitive is in the config hash; IGP datasets keep theirs (no key)
    assert "primitive" not in GenerationConfig().describe()
    assert GenerationConfig(primitive="held").hash() != GenerationConfig().hash()
    arrays = [read_shard_arrays(held_data / e["file"]) for e in manifest["shards"]]
    data = {k: np.concatenate([a[k] for a in arrays]) for k in ("grasp_base", "pull_base", "grasped")}
    assert len(data["grasped"]) == 16 and data["grasped"].mean() > 0.8  # the end stays in the hand
    pull_height = HELD.settings.pull_height
    chained = 0
    for k in range(1, 16):
        start, previous_end = data["grasp_base"][k], data["pull_base"][k - 1]
        if np.linalg.norm(start - previous_end) < 0.02:
            chained += 1  # the next pull of a scene starts where the last ended: nothing was let go
        else:  # a new scene, whose end was just taken and lifted to the pull height
            assert start[2] == pytest.approx(pull_height, abs=0.01), (k, start, previous_end)
    assert chained >= 4
    splits, info = open_dataset(held_data, 64, "cpu")
    assert info.primitive == "held"
    assert sum(len(s) for s in splits.values()) == int(data["grasped"].sum())
    assert len(splits["train"]) > 0 and len(splits["validation"]) > 0


def test_ppn_and_dpn_train_on_held_data_and_deri_bot_decides_with_them(held_data, tmp_path, settings):
    from app.control.episode import observe
    from app.perception.segmentation import ColourThresholds
    from app.policy.registry import get_method
    from app.rig.devices import open_episode
    from app.rig.rig import RigRequest

    models = tmp_path / "models"
    report = run_training(["ppn", "dpn"], held_data, "cpu", models / "deri-bot",
                          TrainOptions(epochs=1, batch_size=8), QUIET)
    assert set(report["nets"]) == {"ppn", "dpn"} and report["dataset"]["primitive"] == "held"
    assert sorted(p.name for p in (models / "deri-bot").glob("*.pt")) == ["dpn.pt", "ppn.pt"]
    assert json.loads((models / "deri-bot" / "report.json").read_text())["dataset"]["primitive"] == "held"
    with pytest.raises(UserError, match="no grasps for GPN"):  # nothing was grasped: nothing for GPN
        run_training(["gpn"], held_data, "cpu", tmp_path / "gpn", TrainOptions(epochs=1), QUIET)

    method = get_method("deri-bot")
    policy = method.policy(settings, models, method.additions)  # from <models>/deri-bot/, no GPN
    assert policy.models.gpn is None
    rig = open_episode(RigRequest(fake=True, n_agents=2, rope_attached=True), settings, seed=3)
    try:
        obs = observe(rig, settings, ColourThresholds())
    finally:
        rig.close()
    action = policy.decide(obs)
    assert action is not None and action.grasp is None


def test_deri_bot_refuses_in_one_line_without_its_nets(tmp_path):
    from app.policy.registry import get_method

    (tmp_path / "models").mkdir()
    models = save_untrained_models(tmp_path / "models")  # IGP's trio, no deri-bot/ inside
    assert get_method("deri-bot").models(models) == models / "deri-bot"
    assert get_method("deri-bot-igp-nets").models(models) == models
    line = _one_line(_deri("eval", "--fake", "--task", "fixed-position", "--methods", "deri-bot", "--episodes", "1",
                           "--models", str(models), "--out", str(tmp_path / "out")))
    assert "deri-bot" in line and str(models / "deri-bot") in line and "deri train ppn,dpn" in line
    assert not (tmp_path / "out" / "episodes").exists()


def test_train_takes_a_list_of_nets_and_names_a_bad_one():
    from app.cli.train import parse_nets

    assert parse_nets("dpn,ppn") == ["ppn", "dpn"] and parse_nets("all") == ["gpn", "ppn", "dpn"]
    for bad in ("ppn,xpn", "ppn,ppn", ","):
        with pytest.raises(UserError):
            parse_nets(bad)
    line = _one_line(_deri("train", "ppn,xpn", "--data", "nowhere"))
    assert "xpn" in line and "ppn,dpn" in line
