"""The learned policy's tunables and its methods: the options of each `deri-igp-*` name and DeRi-Bot."""

from __future__ import annotations

from dataclasses import dataclass

from app.policy.additions import DERI_BOT_ADDITIONS, EVERY_ADDITION

MIN_PULL_M = 0.05  # a shorter pull hardly moves the rope: not worth a DPN evaluation
REDRAWS = 20  # tries for a sample whose pull is too short after projection
# onnxruntime threads of a decision at most: two were measured (this project's machines have two
# cores); more than four would mostly wait on each other over batches this small (not measured).
DECISION_THREADS = 4
REGION_PEAK_FRACTION = 0.5  # the masked peak must be this share of the unmasked one to count as in-region
REGRASP_INSET_M = 0.10  # the rope must cross the grasp band this far inside its outer edge: it does not
# lie exactly straight after release, and a rope at the edge is often just out of reach
BAND_TOLERANCE_M = 0.03  # a rope point this near a band cell lies on it: about a map cell's footprint
LET_GO_STEP_M = 0.02  # how finely step 10 searches the way back from the pull point for the grasp band
GRASP_SOURCES = ("gpn", "random", "held")
# How far one more pull is assumed to carry the box in step 8's look-ahead: executed pulls of 0.5-1.2 m
# move it 0.35-0.8 m; this stays below most of them.
LOOKAHEAD_MOVE_M = 0.5
LOOKAHEAD_DIRECTIONS = 31  # pull directions sampled across each agent's cone
DEAD_END_MARGIN_M = 0.05  # DPN's median error on executed pulls (0.050-0.058 m): a landing predicted
# this far inside the success distance may still end outside it


@dataclass(frozen=True)
class DeRiIGPOptions:
    planner: str = "gip"  # "gip" or "lgp"
    grasp: str = "gpn"  # "gpn", "random" (rg: uniform over the RRM) or "held" (DeRi-Bot's attached rope end)
    extra_samples: int = 10  # m; 0: no sampling (ns); their variance is Settings.sample_variance_m2
    seed: int | None = 0
    # our additions this policy runs (app/policy/additions.py names them; steps 1 and 6-10 consult it);
    # frozenset(): the paper's method alone
    additions: frozenset[str] = EVERY_ADDITION


METHOD_OPTIONS: dict[str, DeRiIGPOptions] = {
    "deri-igp-gip": DeRiIGPOptions(planner="gip"),
    "deri-igp-lgp": DeRiIGPOptions(planner="lgp"),
    "deri-igp-ns": DeRiIGPOptions(planner="gip", extra_samples=0),
    "deri-igp-rg": DeRiIGPOptions(planner="gip", grasp="random"),
    # the same planner, sampling and selection as deri-igp-gip: only the primitive differs (Table II)
    "deri-bot": DeRiIGPOptions(planner="gip", grasp="held", additions=DERI_BOT_ADDITIONS),
    "deri-bot-igp-nets": DeRiIGPOptions(planner="gip", grasp="held", additions=DERI_BOT_ADDITIONS),  # IGP's nets
    # the paper's method (Sections III-C to III-F) and its ablations: the same nets, sampling and
    # selection, none of our additions
    "deri-igp-paper-gip": DeRiIGPOptions(planner="gip", additions=frozenset()),
    "deri-igp-paper-lgp": DeRiIGPOptions(planner="lgp", additions=frozenset()),
    "deri-igp-paper-ns": DeRiIGPOptions(planner="gip", extra_samples=0, additions=frozenset()),
    "deri-igp-paper-rg": DeRiIGPOptions(planner="gip", grasp="random", additions=frozenset()),
}
