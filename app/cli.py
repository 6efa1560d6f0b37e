"""The `deri` command line."""

from __future__ import annotations

import os
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

os.environ.setdefault("MUJOCO_GL", "egl")  # offscreen rendering without a display

import typer  # noqa: E402

from typer import Abort, Exit  # noqa: E402

# typer 0.29 carries its own copy of click and raises these for bad flags and values.
from typer._click.exceptions import ClickException, UsageError  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn  # noqa: E402
from rich.table import Table  # noqa: E402

from app.errors import UserError  # noqa: E402

console = Console()
err_console = Console(stderr=True)

app = typer.Typer(add_completion=False,
                  help="DeRi-IGP: move a box by grasping and pulling its ropes, on UR5e arms or in MuJoCo.")


class PolicyName(str, Enum):
    tda = "tda"
    g_tda = "g-tda"


def _prepare_out(out: Path) -> Path:
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"cannot write to --out {out}: {exc.strerror or exc}") from None
    return out


@app.callback()
def _root() -> None:
    """DeRi-IGP on UR5e arms with RealSense D455 cameras, or in a MuJoCo stand-in world (--fake)."""


@app.command()
def run(
    fake: bool = typer.Option(False, "--fake", help="Run in the MuJoCo stand-in world."),
    robot: Optional[str] = typer.Option(None, "--robot", help="Robot type: ur5e."),
    camera: Optional[str] = typer.Option(None, "--camera", help="Camera type: d455."),
    agents: int = typer.Option(2, "--agents", min=1, max=6, help="Number of agents (fake world)."),
    episodes: int = typer.Option(1, "--episodes", min=1, help="Episodes to run."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of the first episode; episode i uses seed+i."),
    policy: PolicyName = typer.Option(PolicyName.tda, "--policy", help="Which policy decides the actions."),
    out: Path = typer.Option(Path("runs/latest"), "--out", help="Folder for summary.json, events.jsonl, PNGs."),
) -> None:
    """Run goal-reaching episodes and report SR, SO, FO and SC."""
    from app.event_log import EventLog, write_json
    from app.episode import run_episode
    from app.metrics import summarise
    from app.plots import plot_episode
    from app.policy.tda import POLICIES
    from app.rig import RigRequest, open_episode
    from app.settings import Settings

    if not fake and robot is None:
        raise UserError("say where to run: --fake for the MuJoCo world, or --robot ur5e --camera d455")
    if not fake:
        if robot != "ur5e":
            raise UserError(f"--robot {robot!r} is not supported; the supported robot is ur5e")
        if camera != "d455":
            raise UserError(f"--camera {camera!r} is not supported; the supported camera is d455")
    request = RigRequest(fake=fake, robot=robot, camera=camera, n_agents=agents)
    settings = Settings()
    if not fake:
        open_episode(request, settings, seed)  # says clearly what is missing on real hardware
    out = _prepare_out(out)
    for stale in ["events.jsonl", *[p.name for p in out.glob("episode_*.png")]]:
        (out / stale).unlink(missing_ok=True)
    chosen = POLICIES[policy.value](settings.grasp_height, settings.pull_height, settings.reach_margin)
    results = []
    console.print(f"[bold]deri run[/] {'fake MuJoCo world' if fake else robot}: {agents} agents, "
                  f"{episodes} episode(s) from seed {seed}, policy {chosen.name}, output in {out}")
    with EventLog(out / "events.jsonl") as log, Progress(
        TextColumn("[progress.description]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TimeElapsedColumn(), console=console, transient=True, disable=episodes == 1,
    ) as progress:
        bar = progress.add_task("episodes", total=episodes)
        for k in range(episodes):
            episode_seed = seed + k

            def show(rec, episode_seed=episode_seed):
                outcome = "refused: " + rec.refused if rec.refused else ("pulled" if rec.grasped else "missed the rope")
                console.print(
                    f"  episode {episode_seed} step {rec.step}: agent {rec.agent} grasp "
                    f"({rec.grasp_world[0]:+.2f}, {rec.grasp_world[1]:+.2f}) -> pull "
                    f"({rec.pull_world[-1][0]:+.2f}, {rec.pull_world[-1][1]:+.2f}), {outcome}; "
                    f"box to target {rec.distance:.3f} m"
                )

            with open_episode(request, settings, episode_seed) as rig:
                result = run_episode(rig, chosen, settings, episode_seed, log, on_step=show)
            results.append(result)
            plot_episode(result, settings.workspace.horizontal_reach(settings.grasp_height),
                         settings.stop_distance, settings.success_distance, out / f"episode_{episode_seed:04d}.png")
            console.print(f"episode {episode_seed}: {'[green]success[/]' if result.success else '[red]failure[/]'}"
                          f" after {result.steps} steps ({result.reason}), final offset {result.final_offset:.3f} m")
            progress.advance(bar)
    summary = summarise(results)
    write_json(out / "summary.json", summary)
    _print_summary(summary, chosen.name)
    console.print(f"wrote {out / 'summary.json'}, {out / 'events.jsonl'} and {len(results)} PNG(s)")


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


def main() -> None:
    """Entry point: user errors end with one line and a non-zero exit, never a traceback."""
    try:
        app(standalone_mode=False)
    except UserError as exc:
        err_console.print(f"deri: error: {exc}", markup=False, highlight=False)
        sys.exit(exc.exit_code)
    except UsageError as exc:
        err_console.print(f"deri: error: {exc.format_message()}", markup=False, highlight=False)
        sys.exit(2)
    except ClickException as exc:
        err_console.print(f"deri: error: {exc.format_message()}", markup=False, highlight=False)
        sys.exit(exc.exit_code)
    except (KeyboardInterrupt, Abort):
        err_console.print("deri: interrupted; arms stopped, everything logged so far is kept", highlight=False)
        sys.exit(130)
    except Exit as exc:
        sys.exit(exc.exit_code)
