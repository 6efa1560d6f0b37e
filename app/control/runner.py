"""Run a series of episodes into an output folder: events as they happen, a PNG per episode, and
summary.json rewritten (atomically) after every episode, so that however the run ends, a kill -9
included, it lists every episode finished so far.

An output folder is cleared only if `deri run` made it: `claim_run_folder` marks a folder it takes
(RUN_MARK) and refuses one that holds another run's files it did not mark, or an evaluation; the CLI
refuses study sessions, datasets and trained models before that (app/cli/common.py)."""

from __future__ import annotations

from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Iterator

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from app.control.episode import run_episode
from app.control.episode_observer import EpisodeObserver, Observers
from app.control.operator import PLAN_ONLY, OperatorControl, StepDisplay
from app.core.episode_result import EpisodeResult, StepRecord
from app.core.errors import UserError
from app.recording.event_log import EventLog, Unreadable, WriteFailed, read_json_file, write_json
from app.reporting.metrics import summarise, summarise_episodes
from app.reporting.episode_plot import plot_episode
from app.recording.png_writer import PngWriter
from app.policy.base import Policy
from app.rig.rig import Rig, RigRequest
from app.rig.devices import open_episode
from app.recording.session import MAX_EPISODES, Session
from app.core.settings import Settings
from app.control.turn_taking import DEFAULT_TIMEOUT_S, turn_taking_for
from app.core.provenance import provenance

OUTPUTS = ("summary.json", "events.jsonl", "episode_*.png", "decisions/episode_*.png", "plans/episode_*.png")
LEFTOVERS = ("summary.json.tmp", ".episode_*.tmp-*.png", "decisions/.episode_*.tmp-*.png",
             "plans/.episode_*.tmp-*.png")  # of a killed run
RUN_MARK = ".deri-run"  # in every folder `deri run` made: only such a folder is ever cleared
_MARK_TEXT = '{"made_by": "deri run", "note": "deri run clears this folder before each run into it"}\n'


def _is_run_folder(out: Path) -> bool:
    """Marked by `deri run`, or made by a `deri run` from before the mark: its summary.json is a run's
    (episodes requested, provenance), which a study session's never is."""
    if (out / RUN_MARK).is_file():
        return True
    try:
        summary = read_json_file(out / "summary.json", 64 << 20)
    except (FileNotFoundError, Unreadable):
        return False
    return isinstance(summary, dict) and {"episodes_requested", "provenance", "episodes"} <= set(summary)


def claim_run_folder(out: Path) -> None:
    """Take `out` for a run: mark it, or refuse, in one line, a folder whose files deri run would
    clear but did not make (someone's events.jsonl, an evaluation's folder)."""
    if (out / "eval.json").exists():
        raise UserError(f"--out {out} holds an evaluation (eval.json): choose another folder for deri run")
    ours = [name for pattern in OUTPUTS for name in sorted(p.name for p in out.glob(pattern))]
    if ours and not _is_run_folder(out):
        raise UserError(f"--out {out} holds files that deri run did not make ({', '.join(ours[:3])}"
                        f"{', ...' if len(ours) > 3 else ''}): choose an empty folder or remove them")
    if not (out / RUN_MARK).is_file():
        try:
            (out / RUN_MARK).write_text(_MARK_TEXT, encoding="utf-8")
        except OSError as exc:
            raise WriteFailed(f"cannot write to --out {out}: {exc.strerror or exc}") from None


def clear_outputs(out: Path) -> None:
    """Remove a previous run's files so that the folder holds one run only; only in a folder that
    deri run made (claim_run_folder)."""
    if not (out / RUN_MARK).is_file():
        raise UserError(f"--out {out} was not made by deri run: nothing in it is removed")
    try:
        for pattern in OUTPUTS + LEFTOVERS:
            for stale in out.glob(pattern):
                stale.unlink()
    except OSError as exc:
        raise WriteFailed(f"cannot clear --out {out}: {exc.strerror or exc}") from None


def describe_step(seed: int, rec: StepRecord) -> str:
    if rec.refused:
        outcome = "refused: " + rec.refused
    elif rec.aborted:
        outcome = "stopped for the human partner"
    else:
        outcome = "pulled" if rec.grasped else "missed the rope"
    # every waypoint: a baseline's lift and pull, or a learned pull and where it lets go (step 10)
    path = " -> ".join(f"({p[0]:+.2f}, {p[1]:+.2f})" for p in rec.pull_world)
    return (f"  episode {seed} step {rec.step}: agent {rec.agent} grasp ({rec.grasp_world[0]:+.2f}, "
            f"{rec.grasp_world[1]:+.2f}) -> pull {path}, {outcome}; box to target {rec.distance:.3f} m")


class StepLines(EpisodeObserver):
    """A line per step on the console and, with `decisions_in`, the learned decision's PNG there."""

    def __init__(self, console: Console, policy: Policy, pngs: PngWriter, decisions_in: Path | None):
        self.console, self.policy, self.pngs, self.decisions_in = console, policy, pngs, decisions_in
        self.seed = 0

    def episode_begins(self, seed: int, rig: Rig) -> None:
        self.seed = seed

    def stepped(self, record: StepRecord) -> None:
        self.console.print(describe_step(self.seed, record))
        if self.decisions_in is not None and (draw := self.policy.decision_plot()) is not None:
            name = f"episode_{self.seed:04d}_step_{record.step:02d}.png"
            self.pngs.submit(draw, self.decisions_in / "decisions" / name)


class ProgressDisplay(StepDisplay):
    """The operator's status line: on a terminal a row of the run's progress display (the phase, and a
    bar for the pull); elsewhere (a pipe, a log) a plain line per phase and per quarter of the pull."""

    def __init__(self, progress: Progress, console: Console):
        self.progress, self.console = progress, console
        self.live = console.is_terminal
        self.task = progress.add_task("", total=1.0, visible=False, count="")
        self._said: tuple | None = None

    def show(self, text: str, fraction: float | None) -> None:
        if self.live:
            self.progress.update(self.task, description=text, completed=fraction or 0.0, visible=True,
                                 count="" if fraction is None else f"{100 * fraction:.0f}%")
            return
        said = (text, None if fraction is None else int(4 * fraction))
        if said != self._said:
            self._said = said
            self.console.print(f"    {text}" + ("" if fraction is None else f" {100 * fraction:.0f}%"),
                               highlight=False)

    def clear(self) -> None:
        """Hidden until the next step, whose elapsed time starts again from zero."""
        self._said = None
        self.progress.reset(self.task, total=1.0, completed=0, visible=False)

    @contextmanager
    def paused(self) -> Iterator[None]:
        """The live display stopped while a question waits for its answer, so that it does not redraw over it."""
        if not self.live:
            yield
            return
        self.progress.stop()
        try:
            yield
        finally:
            self.progress.start()


def run_episodes(request: RigRequest, settings: Settings, policy: Policy, seeds: list[int] | range, out: Path,
                 console: Console, human_timeout: float = DEFAULT_TIMEOUT_S, session: Session | None = None,
                 method: dict | None = None, observer: EpisodeObserver | None = None,
                 operator: OperatorControl | None = None) -> dict:
    """Run the episodes into `out`; for a study session (out is its folder) append to its log with
    an fsync per event, keep the frames, and summarise every episode the session has finished.
    summary.json is written after every episode; a write that fails (a full disk) ends the run with
    one line, the arms stopped and the last good summary kept. `method` (what ran: its name, the
    protocol, its additions) goes into summary.json as it is. `observer` (the live view) is told what
    every episode does as it happens. `operator` (on the rig): the questions before the arms move, the
    status line of each step, the pause to reset the scene between episodes (OperatorControl)."""
    if not seeds:
        raise UserError("no episodes to run")
    if len(seeds) > MAX_EPISODES:
        raise UserError(f"{len(seeds)} episodes are more than the {MAX_EPISODES} a run may have")
    results: list[EpisodeResult] = []
    reach = settings.workspace.horizontal_reach(settings.grasp_height)
    earlier = session.episodes()[0] if session is not None else []  # a resumed session's finished episodes
    kept = [len(earlier) if session is not None and (out / "summary.json").exists() else 0]  # on disk

    def write_summary() -> dict:
        if session is not None:
            summary = summarise_episodes(earlier + summarise(results)["episodes"])
        else:
            summary = summarise(results)
            summary["episodes_requested"] = len(seeds)
        if method is not None:
            summary = {"method": method, **summary}
        if summary["episodes"]:
            write_json(out / "summary.json", {**summary, "provenance": provenance()})
            kept[0] = len(summary["episodes"])
        return summary

    # A wrong host or an absent camera fails here, before a previous run's files are removed.
    pending: Rig | None = open_episode(request, settings, seeds[0])
    try:
        if session is None:
            clear_outputs(out)
        stamp = session.event_stamp() if session is not None else None  # the attempt every event belongs to
        with PngWriter(console) as pngs, EventLog(out / "events.jsonl", fsync=session is not None,
                                                  stamp=stamp) as log, Progress(
            TextColumn("[progress.description]{task.description}"), BarColumn(), TextColumn("{task.fields[count]}"),
            TimeElapsedColumn(), console=console, transient=True, disable=not console.is_terminal,
        ) as progress:
            bar = progress.add_task("episodes", total=len(seeds), visible=len(seeds) > 1, count=f"0/{len(seeds)}")
            if operator is not None:
                operator.display = ProgressDisplay(progress, console)

            # a study session's folder holds only what its README lists: no decision PNGs there
            steps = StepLines(console, policy, pngs, out if session is None else None)
            watchers = Observers(steps, observer) if observer is not None else steps
            for done, seed in enumerate(seeds):
                if done and operator is not None:
                    operator.between_episodes(done, len(seeds))  # before the next episode's rig opens
                rig, pending = pending or open_episode(request, settings, seed), None
                with rig:
                    # a plan-only run moves nothing, so it has no turns to take
                    turns = None if operator is not None and operator.plan_only else \
                        turn_taking_for(rig, request, human_timeout)
                    result = run_episode(rig, policy, settings, seed, log,
                                         turns=turns,
                                         frames=(lambda step, seed=seed: session.frame_sink(seed, step))
                                         if session is not None else None,
                                         observer=watchers, operator=operator)
                results.append(result)
                summary = write_summary()  # before the episode is announced: what is said is on disk
                pngs.submit(partial(plot_episode, result, reach, settings.stop_distance, settings.success_distance),
                            out / f"episode_{seed:04d}.png")
                verdict = "[green]success[/]" if result.success else "[red]failure[/]"
                if result.reason == PLAN_ONLY:
                    console.print(f"episode {seed}: planned, nothing moved; the box is {result.final_offset:.3f} m "
                                  "from the target")
                else:
                    console.print(f"episode {seed}: {verdict} after {result.steps} steps ({result.reason}), "
                                  f"final offset {result.final_offset:.3f} m")
                progress.update(bar, advance=1, count=f"{done + 1}/{len(seeds)}")
    except WriteFailed as exc:  # a full disk: the arms are stopped by now (the rig's `with`)
        said = (f"{out / 'summary.json'} keeps the {kept[0]} finished episode(s)" if kept[0]
                else "no episode had finished")
        raise WriteFailed(f"{exc}; the run stopped, {said}") from None
    finally:
        if pending is not None:
            pending.close()
    return summary
