"""DeRiIGP, the policy object: the decision steps in order (see the package docstring), and make_policy."""

from __future__ import annotations

from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Callable

import numpy as np

from app.core.errors import UserError
from app.core.settings import Settings
from app.core.workspace import Workspace
from app.perception.maps import (
    AgentMaps,
    MapConfig,
    SRPMWindow,
    cell_ground_points,
    make_maps,
    map_pixel_to_ground,
    own_rope_only,
    within_reach,
)
from app.perception.segmentation import ROPE
from app.policy.base import AgentObservation, IGPAction, Observation, Policy
from app.policy.deri_igp.decision import (
    AgentDecision,
    AgentProposal,
    Candidate,
    Decision,
    OutcomePredictor,
    OutcomeQuery,
)
from app.policy.additions import ADDITIONS, EVERY_ADDITION
from app.policy.held_end import held_end_pixel
from app.policy.deri_igp.decision_plot import plot_decision
from app.policy.deri_igp.options import (
    DECISION_THREADS,
    GRASP_SOURCES,
    METHOD_OPTIONS,
    MIN_PULL_M,
    REDRAWS,
    REGRASP_INSET_M,
    DeRiIGPOptions,
)
from app.policy.deri_igp.rope_geometry import PullReach, Tether, far_rope_end, let_go_fraction
from app.policy.deri_igp.scoring import Scores, score_outcomes
from app.policy.nets import encoding
from app.policy.subgoals import PLANNERS, plan


class DeRiIGP(Policy):
    def __init__(self, models, settings: Settings, options: DeRiIGPOptions = DeRiIGPOptions(),
                 name: str = "deri-igp-gip", outcome_predictor: OutcomePredictor | None = None):
        if options.planner not in PLANNERS:
            raise ValueError(f"unknown planner {options.planner!r}; valid: {', '.join(PLANNERS)}")
        if options.grasp not in GRASP_SOURCES:
            raise ValueError(f"unknown grasp source {options.grasp!r}; valid: {', '.join(GRASP_SOURCES)}")
        self.name = name
        self.models = models
        self.outcome_predictor: OutcomePredictor = outcome_predictor or self.dpn_outcomes
        self.config: MapConfig = models.map_config
        self.settings = settings
        self.options = options
        self.rng = np.random.default_rng(options.seed)
        self._episode_start = False
        self.pull_workspace: Workspace = settings.workspace.shrunk(settings.reach_margin)
        self.pull_reach = self.pull_workspace.horizontal_reach(settings.pull_height)  # where pulls end
        self.last_decision: Decision | None = None
        self._bands: dict[tuple, np.ndarray] = {}  # grasp band per camera calibration
        unknown = sorted(set(options.additions) - EVERY_ADDITION)
        if unknown:
            raise ValueError(f"unknown additions {', '.join(unknown)}; valid: {', '.join(ADDITIONS)}")
        self.settles = "settle" in options.additions  # step 7 may end an episode inside the success distance

    def uses(self, addition: str) -> bool:
        """Whether this policy runs one of our additions (app/policy/additions.py)."""
        return addition in self.options.additions

    # -- the decision -----------------------------------------------------------------------------

    def begin_episode(self, truth) -> None:
        self._episode_start = True

    def decide(self, obs: Observation) -> IGPAction | None:
        self.last_decision = None
        if self._episode_start and self.options.seed is not None:
            # Each episode's samples come from the seed and its target alone, not from the episodes the
            # same evaluation worker happened to run before.
            target = np.asarray(obs.target_world, dtype=np.float64)
            self.rng = np.random.default_rng([self.options.seed, *np.frombuffer(target.tobytes(), np.uint32)])
        self._episode_start = False
        estimated = obs.box_world is None
        if estimated:  # beyond the cameras' depth range (distant acquisition): the rope leads to the box
            box = far_rope_end(obs)
            if box is None:
                return None
            obs = replace(obs, box_world=box)
        prepared = [p for p in (self._prepare(i, a, obs) for i, a in enumerate(obs.agents)) if p is not None]
        if not prepared:
            return None
        self._choose_grasps(prepared)
        prepared = [p for p in prepared if p.grasp_pixel is not None]
        if not prepared:
            return None
        pulls = self.models.pull_points(encoding.ppn_input(
            np.stack([p.maps.depth for p in prepared]), np.stack([p.maps.labels for p in prepared]),
            np.stack([p.grasp_pixel for p in prepared]), np.stack([p.maps.srpm for p in prepared])))
        rows = []  # (prepared entry, pull point, proposed)
        agents = []
        for p, eta in zip(prepared, pulls):
            points, dropped = self._pull_candidates(p.start, eta)
            rows += [(p, q, proposed) for q, proposed in points]
            agents.append(AgentDecision(p.index, p.maps, p.subgoal, p.probabilities, p.grasp_pixel,
                                        p.grasp, np.asarray(eta, dtype=float), dropped))
        if not rows:
            return None
        maps = self.outcome_predictor([OutcomeQuery(p, q) for p, q, _ in rows])
        candidates, result = self._score(rows, maps, obs)
        chosen = int(np.argmin([c.score for c in candidates]))
        self.last_decision = Decision(self.name, agents, candidates, maps, chosen, np.asarray(obs.box_world, float),
                                      np.asarray(obs.target_world, float), result.on_region, estimated,
                                      result.declined, result.set_up)
        if result.declined:
            return None
        best = candidates[chosen]
        return IGPAction(best.agent, best.grasp_base,
                         self.pull_path(best, obs.agents[best.agent], np.asarray(obs.target_world, dtype=float)))

    def pull_path(self, best: Candidate, agent: AgentObservation, target_world: np.ndarray) -> tuple[np.ndarray, ...]:
        """Step 10: the chosen pull, then, for one predicted to leave the box within the success
        distance whose pull point is not over the agent's (inset) grasp band, the way back along it
        to where the gripper lets go (`let_go_fraction`)."""
        pull = np.asarray(best.pull_base, dtype=float)
        if not self.uses("let-go") or best.grasp_base is None or np.linalg.norm(best.predicted_world - target_world) >= self.settings.success_distance:
            return (pull,)
        back = np.asarray(best.start_base, dtype=float) - pull
        t = let_go_fraction(agent.to_world(pull)[:2], agent.to_world(best.start_base)[:2], self.grasp_band_world(agent))
        if t == 0.0:
            return (pull,)
        return pull, pull + t * np.array([back[0], back[1], 0.0])  # at the pull height, as the pull ends

    def dpn_outcomes(self, queries: list[OutcomeQuery]) -> np.ndarray:
        """Step 4: DPN's (B, w, w) outcome maps, one batch for every candidate of every agent."""
        proposals = [q.proposal for q in queries]
        return self.models.outcome_maps(encoding.dpn_input(
            np.stack([p.maps.depth for p in proposals]), np.stack([p.dpn_labels for p in proposals]),
            np.stack([p.grasp_pixel for p in proposals]), np.stack([q.pull_base for q in queries]),
            [p.maps.window for p in proposals]))

    def explain(self) -> dict | None:
        return self.last_decision.summary() if self.last_decision is not None else None

    def decision_plot(self) -> Callable[[Path], None] | None:
        if self.last_decision is None:
            return None
        return partial(plot_decision, self.last_decision)  # a Decision is never changed once made

    # -- per agent: subgoal and maps --------------------------------------------------------------

    def _prepare(self, index: int, agent: AgentObservation, obs: Observation) -> AgentProposal | None:
        if agent.frame is None or agent.labels is None or agent.calibration is None:
            raise ValueError("the learned policy needs every agent's frame, labels and calibration in the "
                             "observation (app/control/episode.py observe() puts them there)")
        held = self.options.grasp == "held"
        if held and agent.tcp_base is None:
            raise ValueError("deri-bot needs each agent's tool position (the held rope end) in the observation")
        box_base = agent.to_base(np.asarray(obs.box_world, dtype=float))
        target_base = agent.to_base(np.asarray(obs.target_world, dtype=float))[:2]
        subgoal = plan(self.options.planner, SRPMWindow(box_base[:2], self.config), target_base, self.config.reach_m)
        maps = make_maps(agent.frame, agent.labels, agent.calibration, box_base, subgoal.point, self.config)
        # The paper's s shows every rope; ours (own-rope) only the agent's. DeRi-Bot keeps every rope in
        # s: it does better with every rope than with its own alone.
        every_rope = maps.labels
        labels = own_rope_only(every_rope, maps.reach) if self.uses("own-rope") else every_rope
        maps = replace(maps, labels=labels, srpm=maps.srpm * subgoal.mask)
        proposal = AgentProposal(index, agent, maps, subgoal, self._grasp_band(agent),
                             dpn_labels=every_rope if self.models.dpn_sees_every_rope else labels)
        if held:
            proposal.grasp_pixel = self._held_end_pixel(agent, maps)
            if proposal.grasp_pixel is None:
                return None
            proposal.start = np.asarray(agent.tcp_base, dtype=float)
        return proposal

    # -- grasps -----------------------------------------------------------------------------------

    def _choose_grasps(self, prepared: list[AgentProposal]) -> None:
        if self.options.grasp == "held":
            return
        probabilities = None
        if self.options.grasp == "gpn":
            m = [p.maps for p in prepared]
            probabilities = self.models.grasp_probabilities(encoding.gpn_input(
                np.stack([x.depth for x in m]), np.stack([x.labels for x in m]), np.stack([x.reach for x in m]),
                np.stack([x.rpm for x in m])))
        for k, p in enumerate(prepared):
            allowed = (p.maps.reach == 1) & p.band
            if not allowed.any():
                continue
            weights = allowed.astype(float)
            if probabilities is not None:
                p.probabilities = probabilities[k]
                weighted = weights * probabilities[k]
                if weighted.sum() > 0:  # else the net gives every allowed pixel zero: fall back to uniform
                    weights = weighted
            flat = self.rng.choice(weights.size, p=(weights / weights.sum()).ravel())
            rc = np.array(np.unravel_index(flat, weights.shape))
            agent = p.agent
            ground = map_pixel_to_ground(rc[None], agent.frame.intrinsics, agent.calibration, self.config.size,
                                         labels_full=agent.labels, label=ROPE)[0]
            grasp = np.array([ground[0], ground[1], self.settings.grasp_height])
            if not self.settings.workspace.contains(grasp):  # snapping moved it a few cm out: bring it back
                grasp = self.settings.workspace.project(grasp)
            p.grasp_pixel, p.grasp, p.start = rc, grasp, grasp

    def _grasp_band(self, agent: AgentObservation) -> np.ndarray:
        """Cells within r's reach whose ground point the workspace admits at the grasp height and above
        it, where the IGP primitive comes down from (the test data generation draws its grasps with).
        It depends on the camera alone, so it is kept per calibration."""
        ground = cell_ground_points(agent.frame.intrinsics, agent.calibration, self.config.size)
        key = (agent.frame.intrinsics, agent.calibration.T_base_cam.tobytes(), agent.calibration.ground_plane.tobytes())
        if key not in self._bands:
            band = within_reach(ground, self.config)
            for r, c in zip(*np.nonzero(band)):
                band[r, c] = self.settings.grasp_admitted(ground[r, c])
            self._bands = {key: band, **self._bands} if len(self._bands) < 8 else {key: band}
        return self._bands[key]

    def _held_end_pixel(self, agent: AgentObservation, maps: AgentMaps) -> np.ndarray | None:
        """The held end drawn into s (app/policy/held_end.py, as the held data generation draws it)."""
        return held_end_pixel(agent.tcp_base, agent.frame.intrinsics, agent.calibration, maps.labels, self.config.size)

    # -- pulls ------------------------------------------------------------------------------------

    def _feasible_pull(self, start: np.ndarray, point: np.ndarray) -> np.ndarray:
        """The pull point projected into the workspace less the policies' reach margin (where data
        generation drew its pulls), the straight pull from `start` cut where it would leave it (the
        inner cylinder around the base is not convex). A start outside the margin (a grasp at the edge
        of the reach map) is cut against the full workspace instead."""
        q = self.pull_workspace.project(point)
        ws = self.pull_workspace if self.pull_workspace.contains(start) else self.settings.workspace
        if ws.segment_violation(start, q) is not None:
            q = ws.clip_segment(start, q)
        return q

    def _pull_candidates(self, start: np.ndarray, eta: np.ndarray) -> tuple[list[tuple[np.ndarray, bool]], int]:
        """PPN's pull point and m feasible samples around it; the count of samples dropped."""
        eta = np.asarray(eta, dtype=float)
        points = [(self._feasible_pull(start, eta), True)]
        sigma = float(np.sqrt(self.settings.sample_variance_m2))
        dropped = 0
        for _ in range(self.options.extra_samples):
            for _ in range(REDRAWS):
                sample = eta + np.array([*self.rng.normal(0.0, sigma, 2), 0.0])
                q = self._feasible_pull(start, sample)
                if np.linalg.norm(q - start) >= MIN_PULL_M:
                    points.append((q, False))
                    break
            else:
                dropped += 1
        return points, dropped

    # -- selection --------------------------------------------------------------------------------

    def _score(self, rows, maps: np.ndarray, obs: Observation) -> tuple[list[Candidate], Scores]:
        # DeRi-Bot never lets go of its rope: it needs no next grasp.
        needed = self.options.grasp != "held"
        guard, tether = needed and self.uses("rope-guard"), needed and self.uses("tether-guard")
        proposals = list({id(p): p for p, _, _ in rows}.values())  # once per agent, not per candidate
        bands = {id(p): self.grasp_band_world(p.agent) if guard or tether else None for p in proposals}
        box = np.asarray(obs.box_world, dtype=float)
        tethers = [t for t in (self._tether(p, bands[id(p)], box) for p in proposals) if t is not None] if tether else []
        result = score_outcomes(maps, np.stack([p.subgoal.mask for p, _, _ in rows]),
                                [p.maps.window for p, _, _ in rows], [p.agent.T_world_base for p, _, _ in rows],
                                np.asarray(obs.target_world, dtype=float), box,
                                np.stack([p.agent.to_world(q)[:2] for p, q, _ in rows]),
                                [bands[id(p)] if guard else None for p, _, _ in rows],
                                PullReach(np.array([p.agent.base_xy_world for p in proposals]), self.pull_reach),
                                self.settings.success_distance, np.array([p.index for p, _, _ in rows]), tethers,
                                settle=self.uses("settle"), set_up=self.uses("set-up"),
                                dead_end=self.uses("dead-end"))
        candidates = [Candidate(p.index, p.grasp, p.grasp_pixel, p.start, q, proposed, result.rc[k],
                                result.world[k], bool(result.in_region[k]), bool(result.keeps_grasp[k]),
                                float(result.scores[k]))
                      for k, (p, q, proposed) in enumerate(rows)]
        return candidates, result

    def _tether(self, p: AgentProposal, band_world: np.ndarray, box_world: np.ndarray) -> Tether | None:
        """The agent's rope as step 6 guards it against the other agents' pulls: its free end is the
        own-rope cell of s nearest the base. None when the rope's length is not known or its rope
        does not meet the band now (there is no grasp to keep)."""
        length = p.agent.rope_length_m
        if length is None:
            return None
        ground = cell_ground_points(p.agent.frame.intrinsics, p.agent.calibration, self.config.size)[p.maps.labels == ROPE]
        ground = ground[np.all(np.isfinite(ground), axis=1)]
        if len(ground) == 0:
            return None
        end = p.agent.to_world(ground[np.argmin(np.linalg.norm(ground[:, :2], axis=1))])[:2]
        return Tether.now(p.index, end, float(length), band_world, box_world)

    def grasp_band_world(self, agent: AgentObservation) -> np.ndarray:
        """The agent's grasp band less its outer REGRASP_INSET_M, world x, y."""
        ground = cell_ground_points(agent.frame.intrinsics, agent.calibration, self.config.size)[self._grasp_band(agent)]
        outer = np.max(np.linalg.norm(ground[:, :2], axis=1), initial=0.0)
        ground = ground[np.linalg.norm(ground[:, :2], axis=1) <= outer - REGRASP_INSET_M]
        T = np.asarray(agent.T_world_base, dtype=float)
        return (ground @ T[:3, :3].T + T[:3, 3])[:, :2]


def make_policy(name: str, settings: Settings, models_dir: Path, seed: int | None = 0,
                additions: frozenset[str] | None = None) -> DeRiIGP:
    """A learned method by name (app/policy/registry.py builds them lazily through this), for a process
    that runs episodes.

    Torch runs on one thread: on this project's 2-core machine, shared with the simulation and other
    workers, two made a decision over ten times slower (3.2 s against 0.26 s median at a load average
    of 11), as its threads spin waiting for each other. onnxruntime, which runs the nets where their
    .onnx files are, is set not to spin (app/policy/nets/onnx_nets.py) and takes the cores that are free
    (threads.cpu_threads: one per `deri eval` worker), at most DECISION_THREADS. On the idle 2-core
    machine two threads took a decision from 131-150 to 119-128 ms median (benchmarks/decision_speed.py).
    `additions` replaces the method's own set of our additions (None: the method's)."""
    import torch

    from app.policy.nets.checkpoints import load_models  # torch loads only when a learned method is used
    from app.policy.nets.threads import cpu_threads

    options = METHOD_OPTIONS.get(name)
    if options is None:
        raise UserError(f"unknown learned method {name!r}; valid: {', '.join(METHOD_OPTIONS)}")
    held = options.grasp == "held"  # DeRi-Bot: no grasp to choose, so no GPN
    nets = ("ppn", "dpn") if held else ("gpn", "ppn", "dpn")
    missing = [f"{n}.pt" for n in nets if not (Path(models_dir) / f"{n}.pt").is_file()]
    if held and missing:
        raise UserError(f"{name}: its nets are missing from {models_dir} ({', '.join(missing)}); make them with "
                        f"`deri datagen --primitive held --out DIR --instances N` and "
                        f"`deri train ppn,dpn --data DIR --out {models_dir}`")
    torch.set_num_threads(1)
    models = load_models(Path(models_dir), threads=min(cpu_threads(), DECISION_THREADS), nets=nets)
    if additions is not None:  # the command line's --with / --without (app/policy/additions.py)
        options = replace(options, additions=frozenset(additions))
    return DeRiIGP(models, settings, replace(options, seed=seed), name)
