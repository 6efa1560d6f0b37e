"""`deri run`: goal-reaching episodes on the fake world or the lab's rig, optionally in a study session."""

from __future__ import annotations

import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from app.cli.common import console, default_out, prepare_out
from app.core.errors import UserError
from app.core.settings import PROTOCOLS
from app.policy.additions import ADDITIONS
from app.policy.registry import check_protocol, method_names


class HumanPartner(str, Enum):
    none = "none"
    sim = "sim"
    camera = "camera"
    keys = "keys"
    camera_keys = "camera+keys"


class ConfirmMode(str, Enum):
    step = "step"
    motion = "motion"
    off = "off"


class HumanBehaviour(str, Enum):
    cooperative = "cooperative"
    idle = "idle"
    erratic = "erratic"


def run(
    fake: bool = typer.Option(False, "--fake", help="Run in the MuJoCo stand-in world."),
    robot: Optional[str] = typer.Option(None, "--robot", help="Robot type: ur5e."),
    camera: Optional[str] = typer.Option(None, "--camera",
                                         help="Camera type: d455, or fake (the simulated camera on a MuJoCo "
                                              "world that follows the arms)."),
    host: list[str] = typer.Option([], "--host", help="A UR controller's address; once per arm."),
    serial: list[str] = typer.Option([], "--serial", help="A D455's serial; once per arm, in --host order."),
    record: Optional[Path] = typer.Option(None, "--record", help="Record the camera's streams (.db3)."),
    replay: Optional[Path] = typer.Option(None, "--replay", help="Play this camera recording instead."),
    config: Optional[Path] = typer.Option(None, "--config",
                                          help="Rig config (TOML): agents, limits, settings; flags override it."),
    agents: int = typer.Option(2, "--agents", min=1, max=6, help="Number of agents (fake world)."),
    episodes: int = typer.Option(1, "--episodes", min=1, help="Episodes to run."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the first episode; episode i uses seed+i."),
    max_steps: Optional[int] = typer.Option(None, "--max-steps", min=1, max=10_000,
                                            help="End an episode after this many actions (default: the "
                                                 "settings', 20); a short dry run on a new rig."),
    policy: str = typer.Option("deri-igp-gip", "--policy",
                               help=f"Which method decides the actions: {', '.join(method_names(hardware=True))}; "
                                    f"with --fake also {', '.join(method_names(fake_only=True))}."),
    out: Path = typer.Option(default_out("latest"), "--out", help="Folder for summary.json, events.jsonl, PNGs."),
    human: HumanPartner = typer.Option(HumanPartner.none, "--human",
                                       help="A human partner with priority: sim is the simulated one (--fake); "
                                            "on UR5e arms seen by the glove in the cameras, a key pressed in "
                                            "the terminal, or both (with --camera fake the simulated one acts)."),
    human_behaviour: HumanBehaviour = typer.Option(HumanBehaviour.cooperative, "--human-behaviour",
                                                   help="How the simulated human acts (--fake, --camera fake)."),
    human_timeout: float = typer.Option(5.0, "--human-timeout", min=0.5, max=120.0,
                                        help="Seconds the human must be idle before a robot acts."),
    models: Optional[Path] = typer.Option(None, "--models",
                                          help="Checkpoints of the learned methods (`deri train --out`) "
                                               "[default: the shipped cpu-preset models]."),
    session: Optional[Path] = typer.Option(None, "--session",
                                           help="Record into this study session (from `deri session new`)."),
    survey: bool = typer.Option(True, "--survey/--no-survey", help="Ask the survey after a session's run."),
    with_: Optional[str] = typer.Option(None, "--with", help=f"Our additions to switch on (learned methods): "
                                        f"{', '.join(ADDITIONS)}."),
    without: Optional[str] = typer.Option(None, "--without", help="Our additions to switch off, e.g. settle."),
    protocol: str = typer.Option("paper", "--protocol",
                                 help=f"Episode rules: {' or '.join(PROTOCOLS)} (paper: Section V-C, no method "
                                      "stops early; settle: any may end inside the success distance)."),
    view: bool = typer.Option(False, "--view",
                              help="Show the run live in a Rerun viewer (one already running, or one it starts): "
                                   "each agent's colour, depth and segmentation, the policy's maps, every "
                                   "candidate pull and the chosen one, the box's path, the human partner."),
    rrd: Optional[Path] = typer.Option(None, "--rrd", help="Save the same view to this Rerun file (.rrd; open it "
                                       "with `rerun FILE`); a study session saves view.rrd beside its log."),
    confirm: Optional[ConfirmMode] = typer.Option(
        None, "--confirm", help="On UR5e arms, what the operator confirms (y/n) before the arms move: step (each "
                                "step's grasp and pull, drawn over the camera image in plans/ and given in the base "
                                "frame), motion (every motion) or off [default: step; off against emulated "
                                "controllers, --camera fake]."),
    plan_only: bool = typer.Option(False, "--plan-only",
                                   help="On UR5e arms: perceive and decide on the live cameras, draw and say each "
                                        "episode's plan, never move an arm."),
    reset_pause: bool = typer.Option(True, "--reset-pause/--no-reset-pause",
                                     help="On UR5e arms, wait between episodes until the operator has reset the "
                                          "scene and pressed Enter (never for a simulated scene)."),
) -> None:
    """Run goal-reaching episodes and report SR, SO, FO and SC."""
    params = dict(fake=fake, robot=robot, camera=camera, agents=agents, episodes=episodes, seed=seed,
                  max_steps=max_steps, policy=policy, human=human.value, human_behaviour=human_behaviour.value,
                  human_timeout=human_timeout, hosts=host, serials=serial,
                  record=str(record) if record else None, replay=str(replay) if replay else None,
                  config=str(config) if config else None, models=str(models) if models else None,
                  with_=with_, without=without, protocol=protocol,
                  confirm=confirm.value if confirm is not None else None, plan_only=plan_only, reset_pause=reset_pause)
    execute_run(params, out, session, survey, view=view, rrd=rrd)


def _log_hardware_to(path: Path) -> None:
    """The adapters' log (retries, faults, stops) goes into the run's folder, kept with its events,
    instead of onto the terminal, where an error is one line."""
    import logging

    handler = logging.FileHandler(path, encoding="utf-8")
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    hardware = logging.getLogger("app.hardware")
    hardware.setLevel(logging.INFO)
    hardware.addHandler(handler)


def _device_output_to_log() -> None:
    """On the rig, what ur-rtde prints itself goes into hardware.log with the adapters' lines, until the
    process ends: its threads may still print while the rig is released and the interpreter exits."""
    import logging

    from app.hardware.library_output import redirect_library_output

    redirect_library_output(logging.getLogger("app.hardware.ur_rtde"))


def _operator_confirms(question: str) -> bool:
    """Ask on the terminal and read one line from stdin: only an explicit y or yes confirms, n or no
    declines, any other answer repeats the question; the end of input (nobody there, a non-interactive
    run) declines, and is said as such."""
    while True:
        console.print(f"[bold yellow]{question}[/] type y or n and Enter: ", end="")
        answer = sys.stdin.readline()
        if not answer:
            console.print("end of input (stdin is closed): not confirmed", highlight=False)
            return False
        console.print()
        if answer.strip().lower() in ("y", "yes", "n", "no"):
            return answer.strip().lower() in ("y", "yes")
        console.print(f"answer y or n (not {answer.strip()!r})", highlight=False)


def _operator_answer(prompt: str) -> str | None:
    """One line the operator types after `prompt`; None at the end of input (stdin closed)."""
    from rich.markup import escape

    console.print(f"[bold yellow]{escape(prompt)}[/]", end="", highlight=False, soft_wrap=True)
    answer = sys.stdin.readline()
    console.print()
    return answer if answer else None


def _say(text: str) -> None:
    console.print(text, highlight=False, soft_wrap=True)


def _operator(params: dict, request, config, out: Path):
    """The operator's control of a run on UR5e arms (app/control/operator.py); None in the fake world,
    where --confirm and --plan-only have nothing to hold back."""
    from app.control.operator import OperatorControl
    from app.rig.config import ready_joints

    if request.fake:
        return None
    simulated_scene = request.camera == "fake"  # emulated controllers: nothing physical moves, the world redraws
    confirm = params.get("confirm") or ("off" if simulated_scene else "step")
    return OperatorControl(_operator_answer, _say, confirm, bool(params.get("plan_only")),
                           ready_joints(config, request.n_agents),
                           reset_pause=bool(params.get("reset_pause", True)) and not simulated_scene,
                           plans=out / "plans")


def execute_run(params: dict, out: Path, session_folder: Path | None, survey: bool,
                seeds: list[int] | None = None, view: bool = False, rrd: Path | None = None) -> None:
    """Check the run's parameters, run it (into a study session when given), report it."""
    from dataclasses import replace

    from app.policy.registry import get_method
    from app.rig.rig import RigRequest
    from app.control.runner import claim_run_folder, run_episodes
    from app.recording.event_log import WriteFailed
    from app.recording.session import MAX_EPISODES, Session
    from app.core.settings import Settings

    fake, robot, camera, human = params["fake"], params["robot"], params["camera"], params["human"]
    if seeds is None and params["episodes"] > MAX_EPISODES:  # a typo, not a plan: 10^12 would take millennia
        raise UserError(f"--episodes {params['episodes']} is more than the {MAX_EPISODES} a run may have; "
                        f"run them in series of at most {MAX_EPISODES}")
    method = get_method(params["policy"], fake, "--policy")  # an unknown name fails before anything starts
    protocol = check_protocol(params.get("protocol") or "paper")
    additions = method.additions_for(params.get("with_"), params.get("without"), protocol)
    config_path = params.get("config")
    if not fake and robot is None and config_path is None:
        raise UserError("say where to run: --fake for the MuJoCo world, or --robot ur5e --host H --camera d455|fake")
    if human == "sim" and not fake:
        raise UserError("--human sim is the simulated partner of the fake world: add --fake")
    if human not in ("none", "sim") and fake:
        raise UserError(f"--human {human} watches a partner beside UR5e arms (--robot ur5e); the fake world's "
                        "partner is --human sim")
    rig_config = None
    if fake:
        if config_path or robot or params.get("hosts"):
            raise UserError("--fake runs the fake world's own arms: --robot, --host and --config are for UR5e arms "
                            "(--camera fake drives them under a simulated camera)")
        request = RigRequest(fake=True, n_agents=params["agents"], human=None if human == "none" else human,
                             human_behaviour=params["human_behaviour"])
        settings = Settings()
    else:
        from app.rig.config import hardware_request, load_rig_config

        rig_config = load_rig_config(config_path) if config_path else None
        request, settings = hardware_request(
            rig_config, robot, camera, params.get("hosts", []),
            params.get("serials", []), params.get("record"), params.get("replay"), _operator_confirms)
        params = {**params, "robot": request.robot, "camera": request.camera, "agents": request.n_agents}
        if human != "none":
            request = replace(request, human=human, human_behaviour=params["human_behaviour"])
        robot = f"{request.robot} at {', '.join(a.host for a in request.agents)}, camera {request.camera}"
    if fake and (params.get("confirm") or params.get("plan_only")):
        raise UserError("--confirm and --plan-only hold back UR5e arms (--robot ur5e); the fake world's arms "
                        "move without asking")
    if params.get("max_steps"):  # the flag over the config file's settings
        settings = replace(settings, max_steps=params["max_steps"])
    settings = replace(settings, protocol=protocol)
    session = None
    if session_folder is not None:
        session = Session(session_folder)
        from app.cli.session import start_session_run

        start_session_run(session, params, settings, request, seeds)
        out = session.folder
    out = prepare_out(out, its_session=session is not None)
    if session is None:
        claim_run_folder(out)  # a folder deri run did not make is refused, never cleared
    operator = _operator(params, request, rig_config, out)
    if not fake:
        _log_hardware_to(out / "hardware.log")
        _device_output_to_log()
    seeds = seeds if seeds is not None else range(params["seed"], params["seed"] + params["episodes"])
    mine = additions if method.learned else None
    chosen = method.policy(settings, Path(params["models"]), mine) if params.get("models") else \
        method.policy(settings, additions=mine)
    what = {"name": method.label(additions, protocol), "policy": method.name, "protocol": protocol,
            "additions": [n for n in ADDITIONS if n in additions] if method.learned else []}
    request = replace(request, rope_attached=method.rope_attached)
    partner = f", human partner {human} ({params['human_behaviour']}, {params['human_timeout']:g} s timeout)" \
        if human != "none" else ""
    console.print(f"[bold]deri run[/] {'fake MuJoCo world' if fake else robot}: {params['agents']} agents, "
                  f"{len(seeds)} episode(s) from seed {seeds[0] if seeds else '-'}, policy {what['name']}, "
                  f"protocol {protocol}{partner}, "
                  f"output in {out}")
    if operator is not None:
        console.print("  plan only: the arms never move" if operator.plan_only else
                      f"  operator confirms: {operator.confirm} (--confirm step|motion|off); each arm first goes "
                      "to its ready pose", highlight=False)
    from app.control.live_view import open_live_view, session_rrd

    live = open_live_view(view, rrd if rrd is not None or session is None else session_rrd(session.folder))
    if live is not None and live.recording.notice:
        console.print(live.recording.notice, highlight=False, soft_wrap=True)
    try:
        summary = run_episodes(request, settings, chosen, seeds, out, console, params["human_timeout"], session,
                               what, observer=live, operator=operator)
    except BaseException:
        if session is not None:
            try:
                session.update(status="interrupted")
            except WriteFailed:  # a full disk: session.json keeps "running", which says as much
                pass
        raise
    finally:
        # the .rrd finished however the run ended; a write that failed is said once the run has ended well
        incomplete = live.close() if live is not None else None
    if operator is not None and operator.plan_only:  # nothing moved: no score to give
        console.print(f"plan only: {len(summary['episodes'])} episode(s) looked at and decided, nothing moved; the "
                      f"plans are in {out / 'plans'}", highlight=False, soft_wrap=True)
    else:
        _print_summary(summary, f"{what['name']} ({protocol})")
    if incomplete:
        console.print(incomplete, highlight=False, soft_wrap=True)
    saved = f"; the view in {live.recording.rrd}" if live is not None and live.recording.rrd is not None \
        and not incomplete else ""
    console.print(f"wrote {out / 'summary.json'}, {out / 'events.jsonl'} and the episode PNG(s){saved}")
    if session is not None:
        session.update(status="run complete")
        if survey and session.survey() is None:
            from app.cli.session import ask_survey

            ask_survey(session)


def _print_summary(summary: dict, policy: str) -> None:
    def pm(key: str, digits: int = 3) -> str:
        m, s = summary[f"{key}_mean"], summary[f"{key}_std"]
        return "-" if m != m else f"{m:.{digits}f} ± {s:.{digits}f}"

    table = Table(title=f"goal-reaching, {len(summary['episodes'])} episode(s); SO, FO, SC over successes")
    for col in ("method", "SR", "SO (m)", "FO (m)", "SC (steps)"):
        table.add_column(col, justify="right")
    table.add_row(policy, f"{100 * summary['success_rate']:.0f}%", pm("shortest_offset"), pm("final_offset"),
                  pm("step_cost", 2))
    console.print(table)


