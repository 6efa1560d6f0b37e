"""Our additions are switches: the paper's methods run none, and each switch changes the decision where
its step acts. Real parts: the shipped nets, fake-world observations (the episode's start, or with the
target moved where the step acts), the registry's methods."""

from dataclasses import replace

import numpy as np
import pytest

from app.control.episode import observe
from app.control.igp import retreat
from app.core.errors import UserError
from app.core.settings import Settings
from app.perception.segmentation import ColourThresholds
from app.policy.additions import ADDITIONS, EVERY_ADDITION
from app.policy.deri_igp import METHOD_OPTIONS, make_policy
from app.policy.registry import DEFAULT_MODELS, METHODS, get_method, method_names

PAPER_METHODS = ("deri-igp-paper-gip", "deri-igp-paper-lgp", "deri-igp-paper-ns", "deri-igp-paper-rg")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _observation(seed: int, target_offset=None):
    from app.rig.devices import open_episode
    from app.rig.rig import RigRequest

    settings = Settings()
    rig = open_episode(RigRequest(fake=True, n_agents=2), settings, seed=seed)
    try:
        for agent in rig.agents:
            retreat(agent.arm, settings)
        obs = observe(rig, settings, ColourThresholds())
    finally:
        rig.close()
    if target_offset is not None:  # the same scene, the target moved where the step acts
        n = len(obs.target_world)
        offset = np.zeros(n)
        offset[:2] = target_offset
        obs = replace(obs, target_world=np.asarray(obs.box_world, float)[:n] + offset)
    return obs


@pytest.fixture(scope="module")
def policy():
    return make_policy("deri-igp-gip", Settings(), DEFAULT_MODELS)


def _decide(policy, obs, additions):
    policy.options = replace(policy.options, additions=frozenset(additions))
    policy.settles = "settle" in additions
    policy.begin_episode(None)
    action = policy.decide(obs)
    if action is None:
        return None
    return action.agent, tuple(np.round(action.grasp, 5)), tuple(np.round(np.concatenate(action.pull_path), 5))


def test_the_paper_methods_run_no_addition_and_ours_every_one():
    for name in PAPER_METHODS:
        assert METHOD_OPTIONS[name].additions == frozenset(), name
        assert METHODS[name].additions == frozenset() and METHODS[name].switches == frozenset()
        assert name in method_names() and name in method_names(hardware=True)
    for name in ("deri-igp-gip", "deri-igp-lgp", "deri-igp-ns", "deri-igp-rg"):
        assert METHOD_OPTIONS[name].additions == EVERY_ADDITION
        paper = METHOD_OPTIONS[name.replace("deri-igp-", "deri-igp-paper-")]
        assert replace(METHOD_OPTIONS[name], additions=frozenset()) == paper  # the same nets, sampling, selection


def test_the_paper_method_decides_as_a_policy_with_no_addition_and_unlike_ours(policy):
    settings = Settings()
    paper = get_method("deri-igp-paper-gip").policy(settings, DEFAULT_MODELS)
    assert paper.options.additions == frozenset() and not paper.settles
    for seed, offset in ((2, None), (0, (0.12, 0.05))):
        obs = _observation(seed, offset)
        paper.begin_episode(None)
        action = paper.decide(obs)
        mine = (action.agent, tuple(np.round(action.grasp, 5)), tuple(np.round(np.concatenate(action.pull_path), 5))) \
            if action is not None else None
        assert mine == _decide(policy, obs, frozenset())
        assert mine != _decide(policy, obs, EVERY_ADDITION)  # an addition acts here


# (seed, target offset from the box or None for the episode's own target, the addition that acts there),
# found by trying seeds 0-40 with the target as drawn, 0.13 m from the box and 1.2 m beside it (for the
# shipped models: a retrain moves them)
WHERE_IT_ACTS = [
    (0, None, "own-rope"),
    (3, None, "rope-guard"),
    (0, (0.12, 0.05), "settle"),
    (2, (0.12, 0.05), "let-go"),
    (30, (-1.2, 0.0), "set-up"),
]


@pytest.mark.parametrize("seed, offset, addition", WHERE_IT_ACTS)
def test_each_switch_changes_the_decision_where_its_step_acts(policy, seed, offset, addition):
    obs = _observation(seed, offset)
    assert _decide(policy, obs, EVERY_ADDITION - {addition}) != _decide(policy, obs, EVERY_ADDITION)


def test_settle_declines_near_the_goal_and_without_it_a_pull_goes_ahead(policy):
    obs = _observation(0, (0.12, 0.05))
    assert _decide(policy, obs, EVERY_ADDITION) is None and policy.last_decision.declined
    assert _decide(policy, obs, EVERY_ADDITION - {"settle"}) is not None


def test_let_go_adds_the_way_back_only_when_switched_on(policy):
    obs = _observation(2, (0.12, 0.05))
    on, off = _decide(policy, obs, EVERY_ADDITION), _decide(policy, obs, EVERY_ADDITION - {"let-go"})
    assert len(on[2]) == 6 and len(off[2]) == 3  # pull point, then where it lets go; or the pull alone


def test_under_the_paper_protocol_no_method_settles():
    settings = replace(Settings(), protocol="paper")
    assert not get_method("deri-igp-gip").policy(settings, DEFAULT_MODELS).settles
    assert get_method("deri-igp-gip").policy(replace(settings, protocol="settle"), DEFAULT_MODELS).settles


@pytest.mark.parametrize("method, with_, without, protocol, says", [
    ("deri-igp-paper-gip", "settle", None, "settle", "takes no --with/--without"),
    ("tda", None, "settle", "settle", "takes no --with/--without"),
    ("deri-igp-gip", "bogus", None, "settle", "valid: " + ", ".join(ADDITIONS)),
    ("deri-igp-gip", None, "settle,settle", "settle", "more than once"),
    ("deri-igp-gip", "settle", "settle", "settle", "both --with and --without"),
    ("deri-igp-gip", "settle", None, "paper", "no method may stop early"),
    ("deri-bot", None, "let-go", "settle", "deri-bot cannot take let-go"),
])
def test_a_bad_switch_is_one_line_naming_what_is_wrong(method, with_, without, protocol, says):
    with pytest.raises(UserError) as error:
        get_method(method).additions_for(with_, without, protocol)
    assert says in str(error.value) and "\n" not in str(error.value)


def test_switches_and_their_label():
    gip = get_method("deri-igp-gip")
    chosen = gip.additions_for(None, "settle,dead-end", "settle")
    assert chosen == EVERY_ADDITION - {"settle", "dead-end"}
    assert gip.label(chosen, "settle") == "deri-igp-gip --without settle,dead-end"
    assert gip.additions_for(None, None, "paper") == EVERY_ADDITION - {"settle"}
    assert gip.label(gip.additions_for(None, None, "paper"), "paper") == "deri-igp-gip"
    assert get_method("tda").additions_for(None, None, "settle") == frozenset()
