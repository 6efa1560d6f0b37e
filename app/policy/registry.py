"""Every method by the name `deri run --policy` and `deri eval --methods` know it, and what it needs.

A method is built lazily: the learned ones import torch and load their checkpoints only when chosen,
so a missing checkpoint matters only to a run that asks for that method. Learned methods come from
`app.policy.deri_igp.make_policy(name, settings, models_dir) -> Policy`.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from app.core.errors import UserError
from app.policy.additions import ADDITIONS, DERI_BOT_ADDITIONS, EVERY_ADDITION, label, parse_names, resolve
from app.policy.base import Policy
from app.core.settings import Settings

# The shipped checkpoints (gpn.pt, ppn.pt, dpn.pt), found from the checkout whatever the working folder.
DEFAULT_MODELS = Path(__file__).resolve().parents[1] / "models" / "cpu"  # shipped as package data


@dataclass(frozen=True)
class Method:
    name: str
    summary: str
    build: Callable[..., Policy]  # (settings, models_dir, additions) -> Policy
    oracle: bool = False  # reads the simulator's true state: fake world only
    rope_attached: bool = False  # DeRi-Bot: each agent holds its rope's end from the start, pulls only
    learned: bool = False  # needs the trained networks
    additions: frozenset[str] = frozenset()  # our additions it runs by default (app/policy/additions.py)
    switches: frozenset[str] = frozenset()  # those --with / --without may change; none: it takes neither
    models_subfolder: str = ""  # its nets' folder inside the models folder ("": the models folder itself)

    def models(self, models_dir: Path = DEFAULT_MODELS) -> Path:
        """The folder its checkpoints come from: DeRi-Bot's own nets live in <models>/deri-bot/."""
        return Path(models_dir) / self.models_subfolder if self.models_subfolder else Path(models_dir)

    def policy(self, settings: Settings, models_dir: Path = DEFAULT_MODELS,
               additions: frozenset[str] | None = None) -> Policy:
        """The method's policy; `additions` (a learned method's) replaces its default set."""
        if additions is not None and not self.learned:
            raise ValueError(f"{self.name} has no additions")
        chosen = self.additions if additions is None else frozenset(additions)
        if settings.protocol == "paper":  # no method may stop early
            chosen = chosen - {"settle"}
        return self.build(settings, self.models(models_dir), chosen)

    def additions_for(self, with_: str | None = None, without: str | None = None,
                      protocol: str = "paper") -> frozenset[str]:
        """The additions a run of this method uses, from the command line's --with / --without and the
        protocol (under `paper` nothing stops early: settle is off); one line for a bad switch."""
        return resolve(self.name, self.switches, self.additions, with_, without, protocol != "paper")

    def label(self, additions: frozenset[str], protocol: str = "paper") -> str:
        """The name a run of it is recorded under: the method, with the switches that differ from its
        default under the protocol (e.g. 'deri-igp-gip --without settle')."""
        return label(self.name, resolve(self.name, self.switches, self.additions, None, None,
                                        protocol != "paper"), additions)


def _tda(name: str) -> Callable[..., Policy]:
    def build(settings: Settings, models_dir: Path, additions: frozenset[str] = frozenset()) -> Policy:
        from app.policy.tda import POLICIES

        return POLICIES[name](settings.grasp_height, settings.pull_height, settings.reach_margin)

    return build


def _learned(name: str) -> Callable[..., Policy]:
    def build(settings: Settings, models_dir: Path, additions: frozenset[str] | None = None) -> Policy:
        try:
            module = importlib.import_module("app.policy.deri_igp")
        except ModuleNotFoundError as exc:
            if exc.name != "app.policy.deri_igp":
                raise
            raise UserError(f"{name}: the learned policy (app/policy/deri_igp/) is not installed") from None
        return module.make_policy(name, settings, models_dir, additions=additions)

    return build


def _ours(name: str, summary: str) -> Method:
    """One of our learned methods: the paper's pipeline with our additions, each a switch."""
    return Method(name, summary, _learned(name), learned=True, additions=EVERY_ADDITION, switches=EVERY_ADDITION)


def _papers(name: str, summary: str) -> Method:
    """The paper's learned method or an ablation of it: none of our additions, and no switches."""
    return Method(name, summary, _learned(name), learned=True)


METHODS: dict[str, Method] = {m.name: m for m in (
    _ours("deri-igp-gip", "DeRi-IGP with our additions, geometric intersection subgoal planner"),
    _ours("deri-igp-lgp", "DeRi-IGP with our additions, linear greedy subgoal planner"),
    _ours("deri-igp-ns", "DeRi-IGP with our additions, without action sampling"),
    _ours("deri-igp-rg", "DeRi-IGP with our additions, a random grasp on the reachable rope"),
    _papers("deri-igp-paper-gip", "DeRi-IGP as the paper describes it, GIP subgoals"),
    _papers("deri-igp-paper-lgp", "DeRi-IGP as the paper describes it, LGP subgoals"),
    _papers("deri-igp-paper-ns", "DeRi-IGP as the paper describes it, without action sampling"),
    _papers("deri-igp-paper-rg", "DeRi-IGP as the paper describes it, a random grasp on the reachable rope"),
    Method("deri-bot", "DeRi-Bot: rope end held from the start, pull only, its own PPN and DPN (held data)",
           _learned("deri-bot"), rope_attached=True, learned=True, additions=DERI_BOT_ADDITIONS,
           switches=DERI_BOT_ADDITIONS, models_subfolder="deri-bot"),
    # DeRi-Bot's primitive with IGP's nets: beside deri-bot, what its own data changes
    Method("deri-bot-igp-nets", "DeRi-Bot's held-end pull deciding with IGP's PPN and DPN (the old stand-in)",
           _learned("deri-bot-igp-nets"), rope_attached=True, learned=True, additions=DERI_BOT_ADDITIONS,
           switches=DERI_BOT_ADDITIONS),
    Method("tda", "tension-driven, on the perceived state", _tda("tda")),
    Method("g-tda", "goal-directed tension-driven, on the perceived state", _tda("g-tda")),
    Method("tda-oracle", "tension-driven, on the simulator's true state", _tda("tda-oracle"), oracle=True),
    Method("g-tda-oracle", "goal-directed tension-driven, on the simulator's true state", _tda("g-tda-oracle"),
           oracle=True),
)}


def method_names(hardware: bool = False, fake_only: bool = False) -> list[str]:
    """The methods' names, all of them or those that run on the lab's rig (`hardware`) or only in the fake
    world (`fake_only`: the oracles, and DeRi-Bot, whose rope ends start in the grippers)."""
    def fake_world_only(m: Method) -> bool:
        return m.oracle or m.rope_attached

    return [m.name for m in METHODS.values()
            if (not hardware or not fake_world_only(m)) and (not fake_only or fake_world_only(m))]


def get_method(name: str, fake: bool = True, option: str = "method") -> Method:
    """The method called `name`; one line naming the valid ones when there is none, or when an oracle
    is asked for on hardware."""
    method = METHODS.get(name)
    if method is None:
        raise UserError(f"unknown {option} {name!r}; valid methods: {', '.join(METHODS)}")
    if method.oracle and not fake:
        raise UserError(f"{name} reads the simulator's true state and runs only with --fake; "
                        f"on hardware use {name.removesuffix('-oracle')}")
    if method.rope_attached and not fake:
        raise UserError(f"{name} starts with each rope's end in its gripper, which only the fake world sets up: "
                        "add --fake")
    return method


def check_protocol(name: str) -> str:
    """`--protocol`'s value, or one line listing the valid ones."""
    from app.core.settings import PROTOCOLS

    if name not in PROTOCOLS:
        raise UserError(f"unknown --protocol {name!r}; valid: {', '.join(PROTOCOLS)}")
    return name


@dataclass(frozen=True)
class Entry:
    """One entry of --methods: a method with its own switches, written `NAME/-ADDITION/+ADDITION`
    (e.g. 'deri-igp-gip/-rope-guard'); the same method may be listed again with other switches."""

    method: Method
    with_: tuple[str, ...] = ()
    without: tuple[str, ...] = ()

    @property
    def text(self) -> str:
        """The entry as --methods writes it."""
        return self.method.name + "".join(f"/+{n}" for n in self.with_) + "".join(f"/-{n}" for n in self.without)

    def additions_for(self, with_: str | None = None, without: str | None = None,
                      protocol: str = "paper") -> frozenset[str]:
        """The additions this entry runs: the global --with / --without where the method takes switches
        (a method that takes none runs as it is), and the entry's own switches over them."""
        if not self.method.switches:
            return self.method.additions_for(None, None, protocol)
        if "settle" in self.with_ and protocol == "paper":
            raise UserError(f"--methods entry {self.text!r}: under --protocol paper no method may stop early; "
                            "use --protocol settle")
        own = set(self.with_) | set(self.without)
        added = [n for n in parse_names(with_, "--with") if n not in own] + list(self.with_)
        removed = [n for n in parse_names(without, "--without") if n not in own] + list(self.without)
        return self.method.additions_for(",".join(added), ",".join(removed), protocol)

    def dropping(self, addition: str) -> Entry:
        """This entry without one more addition (a leave-one-out row)."""
        return Entry(self.method, tuple(n for n in self.with_ if n != addition), self.without + (addition,))


def parse_entry(text: str, fake: bool = True) -> Entry:
    """One --methods entry, `NAME` or `NAME/-ADDITION/+ADDITION...`; one line for an unknown name or
    addition, a switch on a method that takes none, or an addition switched twice."""
    name, *switches = [part.strip() for part in text.split("/")]
    method = get_method(name, fake, "--methods entry")
    if not switches:
        return Entry(method)
    where = f"--methods entry {text!r}"
    bad = [s for s in switches if s[:1] not in "+-" or len(s) < 2]
    if bad:
        raise UserError(f"{where}: each switch is /-ADDITION or /+ADDITION, not {bad[0]!r}; "
                        f"additions: {', '.join(ADDITIONS)}")
    if not method.switches:
        raise UserError(f"{where}: {name} takes no switches (only our learned methods do: deri-igp-gip, -lgp, "
                        "-ns, -rg, deri-bot)")
    names = parse_names(",".join(s[1:] for s in switches), where)  # unknown or repeated: one line
    refused = [n for n in names if n not in method.switches]
    if refused:
        raise UserError(f"{where}: {name} cannot take {', '.join(refused)}; it takes "
                        f"{', '.join(n for n in ADDITIONS if n in method.switches)}")
    return Entry(method, tuple(s[1:] for s in switches if s[0] == "+"),
                 tuple(s[1:] for s in switches if s[0] == "-"))


def parse_methods(text: str, fake: bool = True) -> list[Entry]:
    """A comma-separated list of --methods entries (parse_entry), each once."""
    texts = [n.strip() for n in text.split(",") if n.strip()]
    if not texts:
        raise UserError(f"--methods is empty; valid methods: {', '.join(METHODS)}")
    repeated = sorted({n for n in texts if texts.count(n) > 1})
    if repeated:
        raise UserError(f"--methods names {', '.join(repeated)} more than once")
    return [parse_entry(n, fake) for n in texts]


def as_entry(method: Method | Entry) -> Entry:
    return method if isinstance(method, Entry) else Entry(method)


def resolve_entries(entries: list[Method | Entry], with_: str | None = None, without: str | None = None,
                    protocol: str = "paper") -> list[tuple[Entry, frozenset[str], str]]:
    """Each entry with the additions it runs and the label it is recorded under (Method.label); one line
    for a global --with / --without that no listed method takes, or two entries that would run the same."""
    entries = [as_entry(e) for e in entries]
    if (with_ or without) and not any(e.method.switches for e in entries):
        entries[0].method.additions_for(with_, without, protocol)  # refuses, naming the method
    resolved = []
    for entry in entries:
        additions = entry.additions_for(with_, without, protocol)
        resolved.append((entry, additions, entry.method.label(additions, protocol)))
    seen: dict[str, str] = {}
    for entry, _, key in resolved:
        if key in seen:
            raise UserError(f"--methods entries {seen[key]!r} and {entry.text!r} both run {key!r} under "
                            f"--protocol {protocol}: list it once")
        seen[key] = entry.text
    return resolved


def leave_one_out(entries: list[Entry], with_: str | None = None, without: str | None = None,
                  protocol: str = "paper") -> list[Entry]:
    """Each entry, and after each one that takes switches one entry per addition it runs, without that
    one (under --protocol paper settle is off already, so it gets no row); a row already listed is not
    repeated."""
    expanded: list[Entry] = []
    listed = {key for _, _, key in resolve_entries(entries, with_, without, protocol)}
    for entry in entries:
        expanded.append(entry)
        if not entry.method.switches:
            continue
        runs = entry.additions_for(with_, without, protocol)
        for name in (n for n in ADDITIONS if n in runs):
            row = entry.dropping(name)
            key = row.method.label(row.additions_for(with_, without, protocol), protocol)
            if key not in listed:
                expanded.append(row)
                listed.add(key)
    return expanded
