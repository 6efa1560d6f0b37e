"""benchmarks/failure_anatomy.py: each failed episode's class, from the event lines a learned method logs."""

import importlib.util
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "benchmarks" / "failure_anatomy.py"
spec = importlib.util.spec_from_file_location("failure_anatomy", SCRIPT)
anatomy = importlib.util.module_from_spec(spec)
spec.loader.exec_module(anatomy)


def step(agent: int, proposing: int, set_up: bool = False, on_region: bool = True) -> dict:
    """A step line with a decision: `proposing` agents had rope in their grasp band."""
    return {"type": "step", "agent": agent, "target": [0.0, 0.0], "distance": 0.25,
            "decision": {"subgoals_base": [[0.0, 0.0]] * proposing, "set_up": set_up,
                         "competed_on_region": on_region, "chosen": {"predicted_world": [0.1, 0.0]}}}


def test_a_rope_lost_is_the_acting_agents_when_the_other_one_goes_on():
    assert anatomy.failure_class([step(0, 2), step(1, 1), step(1, 1)]) == "own rope lost"
    assert anatomy.failure_class([step(0, 2), step(0, 1)]) == "other rope lost"


def test_without_a_lost_rope_a_late_set_up_marks_a_zig_zag():
    late = [step(0, 2, set_up=True)] + [step(k % 2, 2) for k in range(anatomy.ZIGZAG_WINDOW - 1)]
    assert anatomy.failure_class(late) == "zig-zag"
    early = [step(0, 2, set_up=True)] + [step(k % 2, 2) for k in range(anatomy.ZIGZAG_WINDOW)]
    assert anatomy.failure_class(early) == "dead end"


def test_landings_are_the_progress_pulls_only():
    rows = anatomy.landing_rows([step(0, 2), step(1, 2, set_up=True, on_region=False), {"type": "human"}])
    assert rows == [(0.1, 0.25)]
