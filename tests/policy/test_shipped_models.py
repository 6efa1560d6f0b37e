"""The models shipped in app/models/cpu load as the learned policy expects, and drive a fake run."""

import json
import os
import subprocess
import sys

import numpy as np
import torch

from app.perception.maps import SRPMWindow
from app.policy.nets.checkpoints import load_models
from app.policy.deri_igp import make_policy
from app.policy.registry import DEFAULT_MODELS
from app.core.settings import Settings


def test_the_shipped_checkpoints_load_with_their_preset_and_report():
    models = load_models(DEFAULT_MODELS)
    assert models.preset.name == "cpu"
    assert models.map_config.size == 64
    report = json.loads((DEFAULT_MODELS / "report.json").read_text())
    assert set(report["nets"]) == {"gpn", "ppn", "dpn"}
    assert report["dataset"]["instances"]["train"] > 1000
    # their ONNX files were made from these very checkpoints: decisions run in onnxruntime
    assert {models.runtime(net) for net in ("gpn", "ppn", "dpn")} == {"onnxruntime"}


def test_a_fake_run_with_the_learned_policy_weighs_eleven_candidates_per_agent(tmp_path):
    env = dict(os.environ)
    done = subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", "run", "--fake",
                           "--policy", "deri-igp-gip", "--seed", "3", "--max-steps", "4", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=600, cwd="/")  # any working folder
    assert done.returncode == 0, done.stderr
    steps = [e for e in map(json.loads, (tmp_path / "events.jsonl").read_text().splitlines()) if e["type"] == "step"]
    assert steps, "the learned policy took no step"
    for step in steps:
        decision = step["decision"]
        assert decision["method"] == "deri-igp-gip"
        agents = len(decision["subgoals_base"])  # the agents with a reachable rope this step
        assert 1 <= agents <= 2
        assert decision["candidates"] + decision["dropped"] == 11 * agents  # PPN's pull + 10 samples each
        assert decision["chosen"]["agent"] == step["agent"]
    pngs = sorted((tmp_path / "decisions").glob("episode_0003_step_*.png"))  # what each decision weighed
    assert [p.name for p in pngs] == [f"episode_0003_step_{s['step']:02d}.png" for s in steps]
    assert all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)


def test_a_run_ends_without_a_pull_not_predicted_to_get_nearer(tmp_path):
    """Step 7 under `--protocol settle` (under `paper` no method may stop early). Seed 2037 with the
    shipped models: after two pulls the box lies within the success distance, and no agent has a pull
    that DPN predicts brings it nearer by more than a pixel of the S-RPM window, so none is made
    (step 7). If the models are retrained, find another such seed with `deri eval --protocol settle`
    (reason settled)."""
    env = dict(os.environ)
    done = subprocess.run([sys.executable, "-c", "from app.cli.main import main; main()", "run", "--fake",
                           "--policy", "deri-igp-gip", "--protocol", "settle", "--seed", "2037",
                           "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=600, cwd="/")
    assert done.returncode == 0, done.stderr
    events = [json.loads(line) for line in (tmp_path / "events.jsonl").read_text().splitlines()]
    assert events[-1]["type"] == "episode" and events[-1]["reason"] == "settled"  # no action, within 0.2 m
    assert events[-1]["success"]  # the box was left where it was
    declined = events[-2]
    assert declined["type"] == "no-action" and declined["decision"]["declined"]
    box, target = declined["decision"]["box_world"], events[-3]["target"]
    now = ((box[0] - target[0]) ** 2 + (box[1] - target[1]) ** 2) ** 0.5
    pixel = SRPMWindow(np.zeros(2), load_models(DEFAULT_MODELS).map_config).resolution
    assert now < Settings().success_distance
    assert declined["decision"]["chosen"]["score"] > now - pixel  # even its best pull gains less than a pixel


def test_the_learned_policy_gives_onnxruntime_the_threads_it_may_use_and_torch_one(monkeypatch):
    before = torch.get_num_threads()
    try:
        for allowed, expected in (("1", 1), ("3", 3), ("16", 4)):  # deri eval's workers set 1; at most 4
            monkeypatch.setenv("OMP_NUM_THREADS", allowed)
            models = make_policy("deri-igp-gip", Settings(), DEFAULT_MODELS).models
            assert torch.get_num_threads() == 1
            assert {s.session.get_session_options().intra_op_num_threads for s in models.onnx.values()} == {expected}
    finally:
        torch.set_num_threads(before)
