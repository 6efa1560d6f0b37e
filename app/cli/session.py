"""`deri session ...`: study sessions with consent, pseudonymous IDs, surveys, audit and export."""

from __future__ import annotations

from datetime import datetime, timezone
from pathlib import Path
from typing import Optional

import typer
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from app.core.errors import UserError, one_line
from app.recording.event_log import write_json
from app.recording.screening import described, find_personal_data, redact
from app.recording.session import (
    CONSENT_TEXT, SURVEY_QUESTIONS, Session, SessionProblem, check_key_file, check_participant, content_hash,
    create_session, export_study, list_sessions, study_folder,
)

from app.cli.common import EndOfInput, answer_or_end, console, prepare_out
session_app = typer.Typer(help="Human-subject study sessions: consent, logging, survey, export.")
ROOT_OPTION = typer.Option(Path("sessions"), "--root", help="Folder that holds the studies.")


def _session(root: Path, study: str, participant: str) -> Session:
    folder = study_folder(root, study) / check_participant(participant)
    if not folder.is_dir():
        raise UserError(f"no session {participant} in study {study!r} under {root}")
    return Session(folder)


@session_app.command("new")
def new(
    study: str = typer.Option(..., "--study", help="Study name (letters, digits, '-', '_')."),
    root: Path = ROOT_OPTION,
    key_file: Optional[Path] = typer.Option(None, "--key-file",
                                            help="CSV linking IDs to names, kept OUTSIDE the session root."),
) -> None:
    """Create a session with the next pseudonymous participant ID, once consent is confirmed."""
    study_folder(root, study)  # validates the name and the key file's place before asking anything
    check_key_file(key_file, root)
    console.print(Panel(CONSENT_TEXT, title="Informed consent"))
    try:
        consent = answer_or_end(lambda: typer.confirm("Has the participant given informed consent?", default=False),
                                "the consent question")
    except EndOfInput:
        raise UserError("no consent (end of input: stdin is closed): no session was created and nothing was "
                        "recorded") from None
    except typer.Abort:  # Ctrl-C at the question: no
        consent = False
    if not consent:
        raise UserError("no consent: no session was created and nothing was recorded")
    name = contact = None
    if key_file is not None:  # asked only for the lab's key file, outside the root
        try:
            name = answer_or_end(lambda: typer.prompt("Participant's name for the key file (never stored in the "
                                                      "session)", default="", show_default=False),
                                 "the participant's name").strip() or None
            contact = answer_or_end(lambda: typer.prompt("Participant's e-mail for the key file (optional, never "
                                                         "stored in the session)", default="", show_default=False),
                                    "the participant's e-mail").strip() or None
        except EndOfInput as exc:
            raise UserError(f"{exc}: no session was created and nothing was recorded") from None
    session = create_session(root, study, key_file, name, contact)
    console.print(f"session {session.folder.name} of study {study}: {session.folder}")
    console.print(f"run it with: deri run --fake --human sim --session {session.folder}")


def ask_survey(session: Session) -> None:
    """The paper's five questions, yes/no and free text, asked in the terminal."""
    console.print(Panel("Five questions about the session (Section V-C of the paper).", title="Survey"))
    answers = []
    meta = session.meta()
    later = (f"no survey was saved; ask it with `deri session survey --study {meta['study']} "
             f"--participant {meta['participant']}`")
    try:
        for i, question in enumerate(SURVEY_QUESTIONS, start=1):
            yes = answer_or_end(lambda: typer.confirm(f"{i}. {question}", default=False), f"survey question {i}")
            comment = answer_or_end(lambda: typer.prompt("   comments (optional)", default="", show_default=False),
                                    f"the comment on survey question {i}")
            answers.append(_screened({"question": question, "yes": bool(yes), "comment": comment.strip()}, i))
    except EndOfInput as exc:
        raise EndOfInput(f"{exc}: {later}") from None
    write_json(session.survey_path, {"time": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                                     "answers": answers})
    session.update(status="complete")
    console.print(f"survey saved to {session.survey_path}")


def _screened(answer: dict, number: int) -> dict:
    """A comment that seems to hold an e-mail address or a phone number is stored with them removed,
    and flagged, unless the experimenter keeps it as typed (it holds nothing personal); the end of
    input keeps nothing."""
    held = find_personal_data(answer["comment"])
    if not held:
        return answer
    console.print(Text(f"   the comment seems to hold {described(held)}: it is stored with them removed and left "
                       "out of the export", style="yellow"))
    try:
        keep = answer_or_end(lambda: typer.confirm("   Experimenter: keep it as typed (it holds nothing personal)?",
                                                   default=False), f"the screening of comment {number}")
    except EndOfInput:
        keep = False
    if keep:
        return {**answer, "screened": held, "kept_as_typed": True}
    return {**answer, "comment": redact(answer["comment"]), "screened": held, "kept_as_typed": False}


@session_app.command("survey")
def survey(study: str = typer.Option(..., "--study"), participant: str = typer.Option(..., "--participant"),
           root: Path = ROOT_OPTION) -> None:
    """Ask (or ask again) the session's survey."""
    ask_survey(_session(root, study, participant))


@session_app.command("resume")
def resume(study: str = typer.Option(..., "--study"), participant: str = typer.Option(..., "--participant"),
           root: Path = ROOT_OPTION,
           survey: bool = typer.Option(True, "--survey/--no-survey")) -> None:
    """Continue an interrupted session: run the episodes it has not finished, with its parameters."""
    from app.cli.run import execute_run

    session = _session(root, study, participant)
    meta = session.meta()
    if "run" not in meta:
        raise UserError(f"session {participant} has not been run yet: start it with deri run --session")
    meta = session.settle_interrupted()  # a killed attempt is marked so; a running one is refused
    finished = {e["seed"] for e in session.episodes()[0]}
    remaining = [s for s in meta["seeds"] if s not in finished]
    if not remaining:
        console.print(f"session {participant}: every episode is finished")
        if meta.get("status") == "interrupted":  # killed after its last episode was logged
            session.update(status="run complete")
        if survey and session.survey() is None:
            ask_survey(session)
        return
    console.print(f"session {participant}: resuming with {len(remaining)} of {len(meta['seeds'])} episodes left")
    execute_run(meta["run"], session.folder, session.folder, survey, seeds=remaining)


def _cell(text: object, style: str = "") -> Text:
    """A table cell as plain text: a log's contents are never read as rich markup."""
    return Text(str(text), style=style)


@session_app.command("list")
def list_(root: Path = ROOT_OPTION, study: Optional[str] = typer.Option(None, "--study")) -> None:
    """The sessions under the root, with their status; a session whose files are not accepted is one
    row saying why."""
    table = Table(title=f"sessions under {root}")
    for col in ("study", "participant", "status", "episodes", "survey"):
        table.add_column(col)
    for session in list_sessions(root, study):
        row = [_cell(session.folder.parent.name), _cell(session.folder.name)]
        try:
            meta = session.meta()
        except SessionProblem as exc:
            table.add_row(*row, _cell(exc.problem, "red"), _cell("-"), _cell("-"))
            continue
        episodes, bad = session.episodes()
        try:
            survey = _cell("yes" if session.survey() else "no")
        except SessionProblem as exc:
            survey = _cell(exc.problem, "red")
        done = f"{len(episodes)}/{len(meta.get('seeds', []))}" + (f" ({len(bad)} bad line(s))" if bad else "")
        status = session.status(meta)
        table.add_row(*row, _cell(status, "yellow" if status == "interrupted" else ""),
                      _cell(done, "yellow" if bad else ""), survey)
    console.print(table)


def _shown(value: object, limit: int = 400) -> str:
    """A value from a session's files (checked: nested at most 32 deep) as one printable line of at
    most `limit` characters."""
    return one_line(str(value), limit)


MAX_SHOWN_AGENTS = 8  # a rig has one or two arms; a damaged file may list any number
PANEL_LEFT_OUT = ("run", "attempts", "provenance", "status", "calibration", "hardware")  # shown in their own way


def _get(record: object, key: str) -> object:
    """record[key] if record is an object that has it (a file's contents may be anything), else None."""
    return record.get(key) if isinstance(record, dict) else None


def _record_lines(meta: dict) -> list[str]:
    """The latest attempt's calibration and devices, one line per agent."""
    lines = []
    calibration = meta.get("calibration")
    if calibration is not None:
        files = _get(calibration, "agents")
        named = "; ".join(f"{_get(f, 'agent')}: {_get(f, 'file')} sha256 {_get(f, 'sha256')}"
                          for f in (files[:MAX_SHOWN_AGENTS] if isinstance(files, list) else []))
        lines.append(f"calibration: {_get(calibration, 'kind')}, hash {_get(calibration, 'hash')}"
                     + (f" ({named})" if named else ""))
    agents = _get(meta.get("hardware"), "agents")
    for i, agent in enumerate(agents[:MAX_SHOWN_AGENTS] if isinstance(agents, list) else []):
        arm, camera = _get(agent, "arm"), _get(agent, "camera")
        arm_text = arm if isinstance(arm, str) else \
            f"{_get(arm, 'model')} serial {_get(arm, 'serial')} at {_get(arm, 'host')}"
        camera_text = camera if isinstance(camera, str) else \
            f"{_get(camera, 'name')} serial {_get(camera, 'serial')}" + \
            (f" (replay {_get(camera, 'replay')})" if _get(camera, "replay") else "")
        lines.append(f"{_get(agent, 'agent') or f'agent {i}'}: arm {arm_text}; camera {camera_text}")
    return [_shown(line) for line in lines]


@session_app.command("show")
def show(study: str = typer.Option(..., "--study"), participant: str = typer.Option(..., "--participant"),
         root: Path = ROOT_OPTION) -> None:
    """A session's metadata, attempts, episodes and survey; names every line of the log it cannot
    read. Only the attempt that finished an episode counts for it."""
    session = _session(root, study, participant)
    meta = session.meta()
    status = session.status(meta)
    lines = [f"status: {status}" + (" (its process is gone: `deri session resume` finishes it)"
                                    if status != meta.get("status") else "")]
    lines += [f"{_shown(k, 80)}: {_shown(v)}" for k, v in meta.items() if k not in PANEL_LEFT_OUT]
    lines += _record_lines(meta)
    console.print(Panel(Text("\n".join(lines)), title=Text(f"{meta['study']} / {meta['participant']}")))
    log = session.log()
    for number, problem in log.bad:
        where = f"events.jsonl line {number}" if number else "events.jsonl"
        console.print(Text(f"{where}: {problem}", style="yellow"), soft_wrap=True)
    attempts = meta.get("attempts", [])
    if attempts:
        table = Table(title="attempts")
        for col in ("attempt", "started", "ended", "outcome", "host, pid", "deri", "calibration", "steps not counted"):
            table.add_column(col)
        for a in attempts:
            outcome = a.get("outcome", "?")
            if outcome == "running" and a is attempts[-1] and status == "interrupted":
                outcome = "interrupted"
            table.add_row(*(_cell(_shown(v, 80)) for v in (
                a["number"], a.get("started", "-"), a.get("ended") or a.get("found") or "-", outcome,
                f"{a.get('host', '?')}, {a.get('pid', '?')}", a.get("build_version", "-"),
                a.get("calibration_hash", "-"), log.not_counted.get(a["number"], 0))))
        console.print(table)
        if len({a.get("calibration_hash") for a in attempts}) > 1:
            console.print(Text("the calibration changed between attempts (see each attempt's hash)", style="yellow"))
    if log.not_counted.get(None):
        console.print(Text(f"{log.not_counted[None]} step event(s) of an unfinished episode, not counted",
                           style="yellow"))
    table = Table(title="episodes")
    for col in ("seed", "success", "FO (m)", "SO (m)", "SC", "attempt", "task time (s)", "human actions",
                "stops for the human", "reason"):
        table.add_column(col, justify="right")
    for e in log.episodes:
        fo, so, task = e["final_offset"], e["shortest_offset"], e["task_time_s"]
        table.add_row(*(_cell(v) for v in (e["seed"], e["success"], "-" if fo is None else f"{fo:.3f}",
                                           "-" if so is None else f"{so:.3f}", e["steps"],
                                           "-" if e["attempt"] is None else e["attempt"],
                                           "-" if task is None else f"{task:.1f}", e["human_actions"],
                                           e["stops_for_human"], _shown(e["reason"]))))
    console.print(table)
    try:
        answers = (session.survey() or {}).get("answers", [])
    except SessionProblem as exc:
        console.print(Text(exc.problem, style="yellow"), soft_wrap=True)
        return
    for i, a in enumerate(answers, start=1):
        comment = a.get("comment", "")
        flag = f" [flagged: {', '.join(a['screened'])}{', kept as typed' if a.get('kept_as_typed') else ''}]" \
            if a.get("screened") else ""
        console.print(Text(f"Q{i} {'yes' if a['yes'] else 'no'}" + (f": {_shown(comment)}" if comment else "")
                           + _shown(flag)))
    if not answers:
        console.print("no survey yet")


@session_app.command("export")
def export(study: str = typer.Option(..., "--study"), root: Path = ROOT_OPTION,
           out: Path = typer.Option(Path("exports"), "--out")) -> None:
    """An archive, a per-episode CSV and a study report; nothing in them identifies a person. A session
    whose files are not accepted is archived as it is, left out of the CSV and report, and named."""
    if out.resolve().is_relative_to(study_folder(root, study).resolve()):
        raise UserError(f"--out {out} lies inside the study's folder {study_folder(root, study)}: export elsewhere")
    if out.is_dir():
        prepare_out(out)  # refuses a session's, a dataset's or the models' folder
    paths = export_study(root, study, out)
    for participant, problem in paths["left_out"]:
        console.print(Text(f"{participant}: {problem}", style="yellow"), soft_wrap=True)
    if paths["not_archived"]:
        console.print(Text(f"not archived (not a regular file, or too large): {', '.join(paths['not_archived'][:5])}"
                           + (", ..." if len(paths["not_archived"]) > 5 else ""), style="yellow"), soft_wrap=True)
    for participant, number, held in paths["comments_left_out"]:
        console.print(Text(f"{participant}: the comment on question {number} is left out (it seemed to hold "
                           f"{described(held)})", style="yellow"), soft_wrap=True)
    console.print(f"exported {paths['episodes']} episodes: {paths['archive']}, {paths['csv']}, {paths['steps']}, "
                  f"{paths['sessions']}, {paths['manifest']}, {paths['report']}",
                  markup=False, highlight=False, soft_wrap=True)


# --- what a session's run records before it starts ---------------------------------------------------

def calibration_record(params: dict, request) -> dict:
    """What the rig's perception is calibrated with, hashed: on the lab's cameras, every agent's
    calibration file as the rig loads it (SHA-256 of its bytes); under a simulated camera, the
    simulator's calibration values, labelled as such."""
    from app.core.files import file_sha256

    if params["fake"] or request.camera == "fake":
        from app.rig.devices import simulated

        values = simulated("calibration-values")()
        return {"kind": "simulator", "hash": content_hash(values),
                "note": "the simulator's calibration values (camera pose on the base, intrinsics), not files"}
    agents = []
    for spec in request.agents:
        path = Path(spec.calibration)
        try:
            digest = file_sha256(path)
        except OSError as exc:
            raise UserError(f"{path}: cannot read agent {spec.name}'s calibration file: {exc.strerror or exc}") from None
        agents.append({"agent": spec.name, "file": path.name, "sha256": digest})
    return {"kind": "files", "hash": content_hash([[a["agent"], a["sha256"]] for a in agents]), "agents": agents}


def hardware_record(params: dict, request) -> dict:
    """The arms and cameras as they name themselves: each UR controller's serial and model over its
    dashboard, each RealSense camera's serial and firmware from librealsense; the fake world's
    devices are named as simulated."""
    if params["fake"]:
        simulated_agent = {"arm": "simulated UR5e (MuJoCo)", "camera": "simulated D455 (MuJoCo)"}
        return {"robot": "fake", "camera": "fake", "agents": [dict(simulated_agent) for _ in range(request.n_agents)],
                "serials": []}
    from app.hardware.identity import realsense_identity, ur_controller_identity

    agents, serials = [], []
    for spec in request.agents:
        arm = ur_controller_identity(spec.host)
        if request.camera == "fake":
            camera = {"serial": None, "name": "simulated D455 (MuJoCo world following the arm)"}
        else:
            camera = realsense_identity(_camera_serial(spec), spec.replay)
        agents.append({"agent": spec.name, "arm": arm, "camera": camera})
        serials += [s for s in (arm["serial"], camera["serial"]) if s]
    return {"robot": request.robot, "camera": request.camera, "agents": agents, "serials": serials}


def _camera_serial(spec) -> str | None:
    """The camera the rig opens for an agent: the one asked for, else the one its calibration was made with."""
    if spec.camera_serial is not None or spec.calibration is None:
        return spec.camera_serial
    from calibration.files import load_calibration

    return load_calibration(spec.calibration)[1].get("camera_serial")


def start_session_run(session: Session, params: dict, settings, request, seeds: list[int] | None) -> int:
    """Record what a session runs with (its parameters once; per attempt the code, the calibration
    and the devices) and start an attempt; its number, which the attempt's events carry. A session
    that has run already is only resumed (`seeds`: the episodes it has not finished), never run again
    with other parameters; one whose process still runs is refused."""
    from dataclasses import asdict

    meta = session.meta()
    if not meta.get("consent", {}).get("given"):
        raise UserError(f"{session.folder}: no consent recorded; nothing is run or recorded")
    where = f"session {meta['participant']} of study {meta['study']}"
    if "run" in meta and seeds is None:
        if meta.get("status") in ("run complete", "complete"):
            survey = (f"; `deri session resume --study {meta['study']} --participant {meta['participant']}` asks "
                      "its survey") if meta.get("status") == "run complete" else ""
            raise UserError(f"{where} has run all its episodes (status {meta['status']}): it is not run again, with "
                            f"these or other parameters; a new run needs a new session (deri session new --study "
                            f"{meta['study']}){survey}")
        raise UserError(f"{where} has been run already (status {session.status(meta)}): `deri session resume "
                        f"--study {meta['study']} --participant {meta['participant']}` runs the episodes it has "
                        "not finished, with its recorded parameters")
    session.settle_interrupted()
    calibration = calibration_record(params, request)
    hardware = hardware_record(params, request)
    planned = list(range(params["seed"], params["seed"] + params["episodes"]))
    if "run" not in meta:
        session.update(run=params, seeds=planned, config_hash=content_hash(asdict(settings)))
    return session.begin_attempt({"calibration_hash": calibration["hash"], "calibration": calibration,
                                  "hardware": hardware, "seeds": list(seeds) if seeds is not None else planned})
