"""Human-subject study sessions, kept as an ethics board expects.

A session folder, `<root>/<study>/<participant>/`, holds only pseudonymous data:
- session.json: study, participant ID (P001, ...), consent time, the run's parameters, seeds,
  config hash, status, and one record per attempt (a run, or a resumed run): its number, when it
  started and ended and how, the process that ran it (host, pid), the code (commit, library
  versions), the calibration hash over the files the rig loaded and the devices' own serials;
- events.jsonl: append-only, flushed and fsynced per event, each event stamped with its attempt
  (who acted, what was seen and chosen, outcomes, distances, the human partner's actions);
- frames/: compressed colour (JPEG) and depth (16-bit PNG, millimetres) per agent and step;
- survey.json: the paper's five questions (Section V-C), yes/no and free text, each comment
  screened for e-mail addresses and phone numbers (screening.py) before it is stored;
- view.rrd, view-2.rrd, ...: the live view's recording of each run (app/control/live_view.py).
Names and contact details never enter the folder: if the lab keeps a key from IDs to people, it
lives outside the root.

A killed run (kill -9, a power cut) cannot say so itself: its session.json keeps "running". Whoever
reads it next sees from the attempt's host, pid and process start time that the process is gone, and
reads the status as "interrupted"; a resumed attempt's events carry its number, and only the attempt
that finished an episode counts for it.

Every file of a session is read bounded and checked (event_log's limits; keys, types and ranges
here), because a log may be damaged or tampered with: a file we do not accept is a `SessionProblem`,
one line naming the file, and a log line we do not accept is named while the rest is shown.
"""


from __future__ import annotations

import csv
import hashlib
import io
import json
import math
import os
import re
import socket
import tarfile
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np

from app.core.errors import UserError, shown
from app.core.provenance import build_version, provenance, software_version
from app.recording.event_log import (
    MAX_LOG_BYTES, EventLog, Unreadable, WriteFailed, iter_lines, read_json_file, write_bytes_atomically,
    write_json,
)
from app.core.frames import Frame
from app.recording.screening import find_personal_data

STUDY_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_-]{0,63}$")
PARTICIPANT_PATTERN = re.compile(r"^P\d{3,}$")
FORMAT_VERSION = 1
STATUSES = ("created", "running", "interrupted", "run complete", "complete")
# The most episodes one run or session may have: a run's summary.json lists every episode, a
# session's seeds are stored in its session.json, and at a few seconds an episode 100000 take days.
MAX_EPISODES = 100_000
META_BYTES = 4 << 20  # session.json with 100000 seeds is about 1.2 MB
SURVEY_BYTES = 256 << 10
MAX_TEXT = 10_000  # characters of a survey comment, a reason, a parameter
MAX_REPORTED = 50  # unreadable log lines named one by one; the rest are counted
MAX_ATTEMPTS = 1000  # runs and resumed runs of one session
OUTCOMES = ("running", "finished", "interrupted")
MAX_STEP_ROWS = 500_000  # steps of a session read into the export's table (a log of 256 MiB holds ~170000)
# Events in which the operator stepped in: a protective stop, an arm fault, a declined motion, and
# an operator's answer other than yes (app/control/operator.py logs each question as "operator").
INTERVENTIONS = ("protective_stop", "arm_fault", "operator_declined")
WAITS = ("turn_wait", "wait")  # the robots' wait for their turn (app/control/turn_taking.py)

SURVEY_QUESTIONS = (  # the paper's user study, Section V-C
    "Did robot actions aid in moving the object to the target?",
    "Are the time and step costs acceptable for the task?",
    "Did you find the robot conduct any irrational action that hindered the progress of moving the "
    "object to the target location?",
    "Did you feel the robot required too much human intervention or guidance?",
    "Was there any moment where you wished the robot should have acted differently?",
)
CONSENT_TEXT = (
    "The participant has read the study information, had their questions answered, and agrees to take "
    "part and to have the robots' camera images, actions and their survey answers recorded under a "
    "pseudonymous ID. They may stop at any time."
)


class SessionProblem(UserError):
    """A file of a session folder that is not accepted: `problem` says it without the root's path."""

    def __init__(self, folder: Path, name: str, reason: str):
        self.problem = f"{name}: {reason}"
        super().__init__(f"{folder / name}: {reason}")


def content_hash(data: object) -> str:
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def check_study(study: str) -> str:
    if not STUDY_PATTERN.match(study):
        raise UserError(f"invalid study name {study!r}: use letters, digits, '-' and '_' (at most 64)")
    return study


def check_participant(participant: str) -> str:
    if not PARTICIPANT_PATTERN.match(participant):
        raise UserError(f"invalid participant ID {participant!r}: IDs look like P001")
    return participant


# --- what a session's files may hold ------------------------------------------------------------------

def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value) -> bool:
    """A finite number; an integer of any size is compared exactly, never converted to a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    return isinstance(value, int) or math.isfinite(value)


def _text(value, key: str, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not isinstance(value, str):
        raise Unreadable(f"{key!r} is {shown(value)}, not text")
    if len(value) > MAX_TEXT:
        raise Unreadable(f"{key!r} has {len(value)} characters, more than {MAX_TEXT}")


def _int_in(value, key: str, low: int, high: int | None = None, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not _is_int(value):
        raise Unreadable(f"{key!r} is {shown(value)}, not a whole number")
    if value < low or (high is not None and value > high):
        raise Unreadable(f"{key!r} is {shown(value)}, not in {low}..{high if high is not None else ''}")


def _number_in(value, key: str, low: float, high: float, optional: bool = False) -> None:
    if value is None and optional:
        return
    if not _is_number(value):
        raise Unreadable(f"{key!r} is {shown(value)}, not a finite number")
    if not low <= value <= high:
        raise Unreadable(f"{key!r} is {shown(value)}, not in {low:g}..{high:g}")


def _bool(value, key: str) -> None:
    if not isinstance(value, bool):
        raise Unreadable(f"{key!r} is {shown(value)}, not true or false")


def _text_list(value, key: str) -> None:
    if not isinstance(value, list) or len(value) > 64:
        raise Unreadable(f"{key!r} is {shown(value)}, not a list of at most 64 texts")
    for item in value:
        _text(item, key)


# deri run's parameters as a session records them (app/cli/run.py): what resuming it runs with
RUN_PARAMETERS = {
    "fake": lambda v, k: _bool(v, k),
    "robot": lambda v, k: _text(v, k, optional=True),
    "camera": lambda v, k: _text(v, k, optional=True),
    "agents": lambda v, k: _int_in(v, k, 1, 6),
    "episodes": lambda v, k: _int_in(v, k, 1, MAX_EPISODES),
    "seed": lambda v, k: _int_in(v, k, 0),
    "max_steps": lambda v, k: _int_in(v, k, 1, 10_000, optional=True),
    "policy": lambda v, k: _text(v, k),
    "human": lambda v, k: _choice(v, k, ("none", "sim", "camera", "keys", "camera+keys")),
    "human_behaviour": lambda v, k: _choice(v, k, ("cooperative", "idle", "erratic")),
    "human_timeout": lambda v, k: _number_in(v, k, 0.5, 120.0),
    "hosts": lambda v, k: _text_list(v, k),
    "serials": lambda v, k: _text_list(v, k),
    "record": lambda v, k: _text(v, k, optional=True),
    "replay": lambda v, k: _text(v, k, optional=True),
    "config": lambda v, k: _text(v, k, optional=True),
    "models": lambda v, k: _text(v, k, optional=True),
}
RUN_REQUIRED = ("fake", "robot", "camera", "agents", "episodes", "seed", "policy", "human", "human_behaviour",
                "human_timeout")


def _choice(value, key: str, choices: tuple[str, ...]) -> None:
    if value not in choices or not isinstance(value, str):
        raise Unreadable(f"{key!r} is {shown(value)}, not one of {', '.join(choices)}")


def check_meta(meta, folder: Path) -> None:
    """Raise `Unreadable` naming the first key of a session.json that is not what `deri` writes."""
    if not isinstance(meta, dict):
        raise Unreadable("not a JSON object")
    for key in ("format", "study", "participant", "consent"):
        if key not in meta:
            raise Unreadable(f"missing key {key!r}")
    if not _is_int(meta["format"]) or meta["format"] != FORMAT_VERSION:
        raise Unreadable(f"format {shown(meta['format'])} is not the supported {FORMAT_VERSION}")
    for key, pattern, where in (("study", STUDY_PATTERN, folder.parent.name),
                                ("participant", PARTICIPANT_PATTERN, folder.name)):
        value = meta[key]
        if not isinstance(value, str) or not pattern.match(value):
            raise Unreadable(f"{key!r} is {shown(value)}, not a valid {key} name")
        if value != where:  # a folder copied or renamed: it would be shown as someone else's
            raise Unreadable(f"{key!r} is {value!r} but the folder says {where!r}")
    consent = meta["consent"]
    if not isinstance(consent, dict) or not isinstance(consent.get("given"), bool):
        raise Unreadable("'consent' is not an object with 'given' true or false")
    if "status" in meta:
        _choice(meta["status"], "status", STATUSES)
    for key in ("created", "software_version", "build_version", "config_hash", "calibration_hash"):
        if key in meta:
            _text(meta[key], key)
    if "seeds" in meta:
        seeds = meta["seeds"]
        if not isinstance(seeds, list) or len(seeds) > MAX_EPISODES:
            raise Unreadable(f"'seeds' is {shown(seeds)}, not a list of at most {MAX_EPISODES} seeds")
        for seed in seeds:
            _int_in(seed, "seeds", 0)
    if "run" in meta:
        run = meta["run"]
        if not isinstance(run, dict):
            raise Unreadable(f"'run' is {shown(run)}, not an object")
        for key in RUN_REQUIRED:
            if key not in run:
                raise Unreadable(f"'run' has no {key!r}")
        for key, value in run.items():
            if key in RUN_PARAMETERS:
                RUN_PARAMETERS[key](value, f"run.{key}")
        if "seeds" not in meta:
            raise Unreadable("'run' is recorded but its 'seeds' are not")
    _int_in(meta.get("attempt"), "attempt", 1, MAX_ATTEMPTS, optional=True)
    if "attempts" in meta:
        attempts = meta["attempts"]
        if not isinstance(attempts, list) or len(attempts) > MAX_ATTEMPTS:
            raise Unreadable(f"'attempts' is {shown(attempts)}, not a list of at most {MAX_ATTEMPTS} attempts")
        for i, attempt in enumerate(attempts):
            check_attempt(attempt, f"attempts[{i}]")
    for key in ("calibration", "hardware"):
        if key in meta and not isinstance(meta[key], dict):
            raise Unreadable(f"{key!r} is {shown(meta[key])}, not an object")


def check_attempt(attempt, key: str) -> None:
    """One attempt's record, as `Session.begin_attempt` writes it."""
    if not isinstance(attempt, dict):
        raise Unreadable(f"{key!r} is {shown(attempt)}, not an object")
    _int_in(attempt.get("number"), f"{key}.number", 1, MAX_ATTEMPTS)
    for name in ("started", "ended", "host", "boot_id", "build_version", "calibration_hash", "found"):
        _text(attempt.get(name), f"{key}.{name}", optional=True)
    _int_in(attempt.get("pid"), f"{key}.pid", 1, 1 << 62, optional=True)
    _int_in(attempt.get("process_start"), f"{key}.process_start", 0, 1 << 62, optional=True)
    if "outcome" in attempt:
        _choice(attempt["outcome"], f"{key}.outcome", OUTCOMES)
    for name in ("provenance", "calibration", "hardware"):
        if name in attempt and not isinstance(attempt[name], dict):
            raise Unreadable(f"'{key}.{name}' is {shown(attempt[name])}, not an object")


EPISODE_KEYS = ("seed", "success", "shortest_offset", "final_offset", "steps", "reason")


def check_episode(event: dict) -> dict:
    """An episode event's record (EPISODE_KEYS), or `Unreadable` naming what is wrong with it."""
    _int_in(event.get("seed"), "seed", 0)
    _bool(event.get("success"), "success")
    for key in ("shortest_offset", "final_offset"):  # null: no distance was measured
        _number_in(event.get(key), key, 0.0, 1000.0, optional=True)
    _int_in(event.get("steps"), "steps", 0, 1_000_000)
    _text(event.get("reason"), "reason")
    return {key: event.get(key) for key in EPISODE_KEYS}


def _attempt_of(event: dict) -> int | None:
    """The attempt an event belongs to; None in a log written before events carried it."""
    attempt = event.get("attempt")
    _int_in(attempt, "attempt", 1, MAX_ATTEMPTS, optional=True)
    return attempt


@dataclass
class StepRow:
    """One robot step as the export's per-step table shows it. Times are on the rig's clock, which
    starts when the episode's rig opens (simulation time in the fake world)."""

    seed: int
    attempt: int | None
    step: int
    agent: int
    time: float | None
    task_time_s: float | None = None  # since the step before (the first: since the rig opened)
    human_actions: int = 0  # the partner's actions while the robots waited for this step's turn
    human_active_s: float = 0.0
    wait_s: float | None = None  # the robots' wait for their turn, where the log holds it
    stops_for_human: int = 0  # motions stopped because the partner started acting
    interventions: int = 0  # protective stops, arm faults, the operator's declines
    grasped: bool | None = None
    refused: bool = False
    distance_m: float | None = None


@dataclass
class _Pending:
    """What the log says happened before the next step of one episode's attempt."""

    human_actions: int = 0
    human_active_s: float = 0.0
    wait_s: float | None = None
    stops_for_human: int = 0
    interventions: int = 0
    last_time: float | None = None


@dataclass
class SessionLog:
    """The log as a study counts it: per episode the attempt that finished it, its steps, and what
    the other attempts left (steps of an episode they did not finish: not counted)."""

    episodes: list[dict]  # EPISODE_KEYS, plus "attempt", "task_time_s" and the episode's totals
    steps: list[StepRow]
    bad: list[tuple[int, str]]
    not_counted: dict[int | None, int]  # attempt -> its step events that no finished episode counts


def _check_step(event: dict) -> StepRow:
    _int_in(event.get("episode_seed"), "episode_seed", 0)
    _int_in(event.get("step"), "step", 0, 1_000_000)
    _int_in(event.get("agent"), "agent", 0, 64)
    _number_in(event.get("time"), "time", 0.0, 1e12, optional=True)
    _number_in(event.get("distance"), "distance", 0.0, 1000.0, optional=True)
    _int_in(event.get("protective_stops"), "protective_stops", 0, 1_000_000, optional=True)
    for key in ("aborted", "grasped"):
        if event.get(key) is not None:
            _bool(event[key], key)
    if event.get("refused") is not None:
        _text(event["refused"], "refused")
    return StepRow(seed=event["episode_seed"], attempt=event.get("attempt"), step=event["step"],
                   agent=event["agent"], time=event.get("time"), stops_for_human=int(bool(event.get("aborted"))),
                   grasped=event.get("grasped"), refused=event.get("refused") is not None,
                   distance_m=event.get("distance"))


def _note(pending: _Pending, event: dict, kind: str) -> None:
    """Add a human, wait or intervention event to what happened before the next step."""
    if kind == "human":
        for key in ("start", "end"):
            _number_in(event.get(key), key, 0.0, 1e12)
        pending.human_actions += 1
        pending.human_active_s += max(0.0, float(event["end"]) - float(event["start"]))
    elif kind in WAITS:
        _number_in(event.get("waited_s"), "waited_s", 0.0, 1e9)
        pending.wait_s = (pending.wait_s or 0.0) + float(event["waited_s"])
    elif kind == "human_stop":
        pending.stops_for_human += 1
    elif kind != "operator" or event.get("answer") not in ("yes", "y"):
        pending.interventions += 1
    for key in ("end", "at_rest", "time"):  # the latest moment the log knows of, for the task time
        if _is_number(event.get(key)) and 0 <= event[key] <= 1e12:
            pending.last_time = max(pending.last_time or 0.0, float(event[key]))


def read_log(path: Path) -> SessionLog:
    """One bounded pass over a session's events.jsonl (see `Session.log`)."""
    episodes: dict[int, tuple[tuple[int, int], dict]] = {}  # seed -> ((attempt, line), record)
    series: dict[tuple[int, int | None], list[StepRow]] = {}  # (seed, attempt) -> its latest run of steps
    pending: dict[tuple[int, int | None], _Pending] = {}
    finished: dict[tuple[int, int | None], tuple[list[StepRow], _Pending]] = {}
    not_counted: dict[int | None, int] = {}
    bad, unnamed, kept = [], 0, 0

    def flag(number: int, problem: str) -> None:
        nonlocal unnamed
        if len(bad) < MAX_REPORTED:
            bad.append((number, problem))
        else:
            unnamed += 1

    def drop(rows: list[StepRow]) -> None:
        for row in rows:
            not_counted[row.attempt] = not_counted.get(row.attempt, 0) + 1

    try:
        for number, event in iter_lines(path, MAX_LOG_BYTES):
            if isinstance(event, Unreadable):
                flag(number, str(event))
                continue
            if not isinstance(event, dict) or not isinstance(event.get("type"), str):
                flag(number, "not an event object with a type")
                continue
            kind = event["type"]
            try:
                attempt = _attempt_of(event)
                if kind == "episode":
                    record = check_episode(event)
                    if len(episodes) >= MAX_EPISODES and record["seed"] not in episodes:
                        flag(number, f"more than {MAX_EPISODES} episodes: not read")
                        continue
                    key = (record["seed"], attempt)
                    rows, before = series.pop(key, []), pending.pop(key, _Pending())
                    earlier = episodes.get(record["seed"])
                    if earlier is not None and earlier[0] > (attempt or 0, number):
                        drop(rows)
                        continue
                    if earlier is not None:  # the same episode finished again: the later one counts
                        drop(finished.pop((record["seed"], earlier[1]["attempt"]), ([], None))[0])
                    episodes[record["seed"]] = ((attempt or 0, number), {**record, "attempt": attempt})
                    finished[key] = (rows, before)
                elif kind == "step":
                    row = _check_step(event)
                    key = (row.seed, attempt)
                    rows = series.setdefault(key, [])
                    if rows and row.step <= rows[-1].step:  # the episode began again: a killed attempt's steps
                        drop(rows)
                        rows.clear()
                    before = pending.pop(key, _Pending())
                    previous = rows[-1].time if rows else 0.0
                    row.task_time_s = None if row.time is None or previous is None else max(0.0, row.time - previous)
                    row.human_actions, row.human_active_s = before.human_actions, before.human_active_s
                    row.wait_s, row.interventions = before.wait_s, before.interventions
                    row.stops_for_human = max(row.stops_for_human, before.stops_for_human)
                    if kept >= MAX_STEP_ROWS:
                        flag(number, f"more than {MAX_STEP_ROWS} steps: not read")
                        continue
                    rows.append(row)
                    kept += 1
                elif kind in ("human", "human_stop", "operator", *WAITS, *INTERVENTIONS):
                    _int_in(event.get("episode_seed"), "episode_seed", 0)
                    _note(pending.setdefault((event["episode_seed"], attempt), _Pending()), event, kind)
            except Unreadable as exc:
                flag(number, f"{kind} event: {exc}")
    except Unreadable as exc:
        flag(0, str(exc))
    for rows in series.values():  # episodes no attempt finished
        drop(rows)
    if unnamed:
        bad.append((0, f"{unnamed} more lines not accepted"))
    counted, steps = [], []
    for seed, (_, record) in episodes.items():
        rows, after = finished.get((seed, record["attempt"]), ([], None))
        after = after or _Pending()
        times = [r.time for r in rows if r.time is not None] + ([after.last_time] if after.last_time else [])
        counted.append({**record, "task_time_s": max(times) if times else None,
                        "human_actions": sum(r.human_actions for r in rows) + after.human_actions,
                        "human_active_s": sum(r.human_active_s for r in rows) + after.human_active_s,
                        "wait_s": _sum_known([r.wait_s for r in rows] + [after.wait_s]),
                        "stops_for_human": sum(r.stops_for_human for r in rows) + after.stops_for_human,
                        "interventions": sum(r.interventions for r in rows) + after.interventions})
        steps.extend(rows)
    return SessionLog(counted, steps, bad, not_counted)


def _sum_known(values: list[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return sum(known) if known else None


def check_survey(survey) -> None:
    if not isinstance(survey, dict):
        raise Unreadable("not a JSON object")
    if "time" in survey:
        _text(survey["time"], "time")
    answers = survey.get("answers")
    if not isinstance(answers, list) or len(answers) > len(SURVEY_QUESTIONS):
        raise Unreadable(f"'answers' is {shown(answers)}, not a list of at most {len(SURVEY_QUESTIONS)} answers")
    for i, answer in enumerate(answers, start=1):
        if not isinstance(answer, dict):
            raise Unreadable(f"answer {i} is {shown(answer)}, not an object")
        _bool(answer.get("yes"), f"answers[{i}].yes")
        _text(answer.get("comment", ""), f"answers[{i}].comment")
        _text(answer.get("question", ""), f"answers[{i}].question")
        if "screened" in answer:
            _text_list(answer["screened"], f"answers[{i}].screened")
        if "kept_as_typed" in answer:
            _bool(answer["kept_as_typed"], f"answers[{i}].kept_as_typed")


def exported_survey(survey: dict) -> tuple[dict, list[tuple[int, list[str]]]]:
    """The survey as an export holds it: every comment screened again, and one that was flagged
    (when it was answered, or now) left out unless the experimenter kept it as typed; with
    (question number, what it held) for each comment left out."""
    answers, left_out = [], []
    for i, answer in enumerate(survey.get("answers", []), start=1):
        comment = answer.get("comment", "")
        held = list(dict.fromkeys([*answer.get("screened", []), *find_personal_data(comment)]))
        if held and not answer.get("kept_as_typed", False):
            answer = {**answer, "comment": "", "left_out_of_export": held}
            left_out.append((i, held))
        answers.append(answer)
    return {**survey, "answers": answers}, left_out


@dataclass
class Session:
    folder: Path

    @property
    def meta_path(self) -> Path:
        return self.folder / "session.json"

    @property
    def events_path(self) -> Path:
        return self.folder / "events.jsonl"

    @property
    def survey_path(self) -> Path:
        return self.folder / "survey.json"

    @property
    def frames_dir(self) -> Path:
        return self.folder / "frames"

    def meta(self) -> dict:
        """session.json, read bounded and checked; a `SessionProblem` if it is not accepted."""
        try:
            meta = read_json_file(self.meta_path, META_BYTES)
            check_meta(meta, self.folder)
        except FileNotFoundError:
            raise UserError(f"{self.folder} is not a session folder (no session.json)") from None
        except Unreadable as exc:
            raise SessionProblem(self.folder, self.meta_path.name, str(exc)) from None
        return meta

    def update(self, **changes) -> dict:
        """Change session.json; a status other than "running" also ends the attempt under way
        (finished for a complete run, interrupted otherwise)."""
        meta = self.meta()
        meta.update(changes)
        status = changes.get("status")
        current = _current_attempt(meta)
        if status not in (None, "running") and current is not None and current.get("outcome") == "running":
            current["outcome"] = "finished" if status in ("run complete", "complete") else "interrupted"
            current["ended"] = _now()
        write_json(self.meta_path, meta)
        return meta

    def begin_attempt(self, record: dict) -> int:
        """Record a new attempt (this process, the code, `record`: calibration, hardware, seeds) and
        mark the session running; its number, which the attempt's events carry."""
        meta = self.meta()
        attempts = meta.get("attempts", [])
        if len(attempts) >= MAX_ATTEMPTS:
            raise UserError(f"session {meta['participant']} has had {MAX_ATTEMPTS} attempts: start a new session")
        number = max((a["number"] for a in attempts), default=0) + 1
        record = {"number": number, "started": _now(), "outcome": "running", **this_process(),
                  "build_version": build_version(), "provenance": provenance(), **record}
        latest = {key: record[key] for key in ("calibration_hash", "calibration", "hardware") if key in record}
        self.update(attempts=[*attempts, record], attempt=number, status="running", **latest)
        with EventLog(self.events_path, fsync=True, stamp={"attempt": number}) as log:
            log.write({"type": "attempt", "started": record["started"], "seeds": record.get("seeds", [])})
        return number

    def event_stamp(self) -> dict:
        """What every event of the attempt under way carries: its number."""
        attempt = self.meta().get("attempt")
        return {"attempt": attempt} if attempt is not None else {}

    def status(self, meta: dict | None = None) -> str:
        """The status as it is: "running" whose process is gone reads "interrupted"."""
        meta = meta if meta is not None else self.meta()
        status = meta.get("status", "created")
        if status == "running" and process_state(_current_attempt(meta)) == "gone":
            return "interrupted"
        return status

    def settle_interrupted(self) -> dict:
        """Before a new attempt: a "running" session whose process is gone is marked interrupted
        (with when that was found); one whose process still runs, or runs on another host, is
        refused in one line."""
        meta = self.meta()
        if meta.get("status") != "running":
            return meta
        current = _current_attempt(meta)
        state = process_state(current)
        where = f"pid {current.get('pid')} on {current.get('host')}" if current else "no process recorded"
        if state == "alive":
            raise UserError(f"session {meta['participant']} is running now ({where}): let it finish or stop it first")
        if state == "unknown" and current is not None:
            raise UserError(f"session {meta['participant']} says it is running on another host ({where}): "
                            "resume it there, where deri can tell whether it still runs")
        if current is not None:
            current["outcome"], current["found"] = "interrupted", f"process gone, found at {_now()}"
        return self.update(attempts=meta.get("attempts", []), status="interrupted")

    def log(self) -> SessionLog:
        """The log as a study counts it: per episode only the attempt that finished it (a killed
        attempt's steps of an episode it did not finish are not counted), with the lines that are
        not accepted (at most MAX_REPORTED named, then one line counting the rest; line number 0
        for a problem of the whole file)."""
        return read_log(self.events_path)

    def frame_sink(self, episode: int, step: int):
        """Where the frames seen after `step` of `episode` go; each written whole or not at all. A
        resumed attempt's frames go to frames/attemptN/, so that none of an earlier attempt's is
        written over and each frame's attempt is that of the events beside it."""
        attempt = self.meta().get("attempt") or 1
        folder = self.frames_dir if attempt == 1 else self.frames_dir / f"attempt{attempt}"
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise WriteFailed(f"cannot write {folder}: {exc.strerror or exc}") from None

        def save(agent: int, frame: Frame) -> None:
            stem = folder / f"e{episode:04d}_s{step:03d}_a{agent}"
            bgr = cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR)
            depth_mm = np.clip(np.round(frame.depth_m * 1000.0), 0, 65535).astype(np.uint16)
            for path, image, params in ((Path(str(stem) + "_rgb.jpg"), bgr, [cv2.IMWRITE_JPEG_QUALITY, 90]),
                                        (Path(str(stem) + "_depth.png"), depth_mm, [])):
                ok, encoded = cv2.imencode(path.suffix, image, params)
                if not ok:
                    raise WriteFailed(f"cannot encode {path}")
                write_bytes_atomically(path, encoded.tobytes(), fsync=False)

        return save

    def episodes(self) -> tuple[list[dict], list[tuple[int, str]]]:
        """The finished episodes' records (EPISODE_KEYS, checked; each once, from the attempt that
        finished it), and (line number, problem) for the log's lines that are not accepted."""
        log = self.log()
        return [{key: e[key] for key in EPISODE_KEYS} for e in log.episodes], log.bad

    def survey(self) -> dict | None:
        """survey.json, read bounded and checked; None if there is none."""
        try:
            survey = read_json_file(self.survey_path, SURVEY_BYTES)
            check_survey(survey)
        except FileNotFoundError:
            return None
        except Unreadable as exc:
            raise SessionProblem(self.folder, self.survey_path.name, str(exc)) from None
        return survey


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _current_attempt(meta: dict) -> dict | None:
    attempts = meta.get("attempts") or []
    number = meta.get("attempt")
    return next((a for a in attempts if a.get("number") == number), attempts[-1] if attempts else None)


def _boot_id() -> str | None:
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip() or None
    except OSError:
        return None


def _process_stat(pid: int) -> tuple[str, int] | None:
    """The process's state letter and start time in clock ticks since boot (proc(5), /proc/PID/stat
    fields 3 and 22): with the pid, the start time tells a process from a later one given the same
    pid. None where /proc does not say."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return fields[0], int(fields[19])
    except (OSError, IndexError, ValueError):
        return None


def _process_start(pid: int) -> int | None:
    stat_fields = _process_stat(pid)
    return stat_fields[1] if stat_fields else None


def this_process() -> dict:
    """Who runs an attempt: host, pid, the process's start time and the boot it runs in."""
    pid = os.getpid()
    return {"host": socket.gethostname(), "pid": pid, "process_start": _process_start(pid), "boot_id": _boot_id()}


def process_state(attempt: dict | None) -> str:
    """Whether the process an attempt names still runs: "alive", "gone", or "unknown" (another
    host, or no process recorded)."""
    if attempt is None or not isinstance(attempt.get("pid"), int) or attempt.get("host") != socket.gethostname():
        return "unknown"
    if attempt.get("boot_id") and _boot_id() and attempt["boot_id"] != _boot_id():
        return "gone"  # the machine has restarted since
    pid = attempt["pid"]
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return "gone"
    except (PermissionError, OverflowError, OSError):
        pass  # a process of another user: it exists
    stat_fields = _process_stat(pid)
    if stat_fields is None:
        # /proc answers for this process but not for that pid: it has ended
        return "gone" if Path("/proc/self/stat").exists() else "alive"
    state, started = stat_fields
    if state in ("Z", "X"):
        return "gone"  # ended, not yet reaped by its parent
    if attempt.get("process_start") is not None and started != attempt["process_start"]:
        return "gone"  # another process, given the same pid later
    return "alive"


def study_folder(root: Path, study: str) -> Path:
    return root / check_study(study)


def create_session(root: Path, study: str, key_file: Path | None, participant_name: str | None,
                   contact: str | None = None) -> Session:
    """A new session with the next free participant ID, after consent was confirmed. The name and
    contact (an e-mail address), if given, go only into the lab's key file, outside the root."""
    folder = study_folder(root, study)
    check_key_file(key_file, root)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        taken = {p.name for p in folder.iterdir() if PARTICIPANT_PATTERN.match(p.name)}
        number = 1
        while f"P{number:03d}" in taken:
            number += 1
        participant = f"P{number:03d}"
        session = Session(folder / participant)
        session.folder.mkdir()
    except OSError as exc:
        raise UserError(f"cannot create a session under {folder}: {exc.strerror or exc}") from None
    now = _now()
    write_json(session.meta_path, {
        "format": FORMAT_VERSION, "study": study, "participant": participant, "created": now,
        "consent": {"given": True, "time": now, "statement_hash": content_hash(CONSENT_TEXT)},
        "software_version": software_version(), "build_version": build_version(), "provenance": provenance(),
        "status": "created",
    })
    if key_file is not None and (participant_name or contact):
        key_file.parent.mkdir(parents=True, exist_ok=True)
        with open(key_file, "a", encoding="utf-8", newline="") as f:
            csv.writer(f).writerow([study, participant, participant_name or "", contact or ""])
    return session


def check_key_file(key_file: Path | None, root: Path) -> None:
    """The key from IDs to people must lie outside the session root, which holds pseudonymous data only."""
    if key_file is not None and _inside(key_file, root):
        raise UserError(f"--key-file {key_file} lies inside the session root {root}: keep the key outside it")


def _inside(path: Path, root: Path) -> bool:
    try:
        path.resolve().relative_to(root.resolve())
        return True
    except ValueError:
        return False


def list_sessions(root: Path, study: str | None = None) -> list[Session]:
    if not root.exists():
        return []
    if not root.is_dir():
        raise UserError(f"--root {root} is not a folder")
    try:
        studies = [study_folder(root, study)] if study else sorted(p for p in root.iterdir() if p.is_dir())
        return [Session(p) for s in studies if s.is_dir() for p in sorted(s.iterdir())
                if PARTICIPANT_PATTERN.match(p.name) and p.is_dir()]
    except OSError as exc:
        raise UserError(f"cannot list the sessions under {root}: {exc.strerror or exc}") from None


def _archived(limit: int, skipped: list[str], replaced: str | None = None):
    """tarfile's filter: folders and regular files of at most `limit` bytes; anything else (a link, a
    device, a FIFO, a file too large to be a session's) is left out and named. `replaced`: a member
    the export writes itself (the screened survey)."""
    def keep(member: tarfile.TarInfo) -> tarfile.TarInfo | None:
        if member.name == replaced:
            return None
        if member.isdir() or (member.isfile() and member.size <= limit):
            return member
        skipped.append(member.name)
        return None

    return keep


EPISODE_COLUMNS = ("participant", "episode_seed", "success", "final_offset_m", "shortest_offset_m", "steps",
                   "reason", "attempt", "task_time_s", "human_actions", "human_active_s", "wait_s",
                   "stops_for_human", "interventions")
STEP_COLUMNS = ("participant", "episode_seed", "step", "attempt", "agent", "task_time_s", "human_actions",
                "human_active_s", "wait_s", "stops_for_human", "interventions", "grasped", "refused",
                "distance_m")
SESSION_COLUMNS = ("participant", "status", "attempts", "episodes_planned", "episodes_finished", "successes",
                   "steps", "task_time_s", "human_actions", "human_active_s", "wait_s", "stops_for_human",
                   "interventions", "steps_not_counted", "survey", "comments_left_out", "calibration",
                   "calibration_hash", "build_version", "git_commit")


def _rounded(value, digits: int = 3):
    return round(value, digits) if isinstance(value, float) else value


def _session_row(meta: dict, status: str, log: SessionLog, survey: dict | None, comments_left_out: int) -> dict:
    episodes = log.episodes
    current = _current_attempt(meta) or {}
    recorded = current.get("provenance") or meta.get("provenance")
    commit = recorded.get("git_commit") if isinstance(recorded, dict) else None
    calibration = meta.get("calibration") or {}
    return {
        "participant": meta["participant"], "status": status, "attempts": len(meta.get("attempts", [])),
        "episodes_planned": len(meta.get("seeds", [])), "episodes_finished": len(episodes),
        "successes": sum(bool(e["success"]) for e in episodes), "steps": sum(e["steps"] for e in episodes),
        "task_time_s": _rounded(_sum_known([e["task_time_s"] for e in episodes])),
        "human_actions": sum(e["human_actions"] for e in episodes),
        "human_active_s": _rounded(sum(e["human_active_s"] for e in episodes)),
        "wait_s": _rounded(_sum_known([e["wait_s"] for e in episodes])),
        "stops_for_human": sum(e["stops_for_human"] for e in episodes),
        "interventions": sum(e["interventions"] for e in episodes),
        "steps_not_counted": sum(log.not_counted.values()),
        "survey": "yes" if survey else "no", "comments_left_out": comments_left_out,
        "calibration": calibration.get("kind", ""), "calibration_hash": meta.get("calibration_hash", ""),
        "build_version": current.get("build_version", meta.get("build_version", meta.get("software_version", ""))),
        "git_commit": commit or "",
    }


def export_study(root: Path, study: str, out: Path) -> dict:
    """An archive of the study's session folders, tables per episode, per step and per session, a
    manifest of what made them and a study report. Only the attempt that finished an episode counts
    in the tables; a survey comment flagged for contact details is left out of the archive's
    survey.json and named, unless the experimenter kept it as typed. A session whose files are not
    accepted stays in the archive as it is and is left out of the tables and the report, each named
    in `left_out`, so that one damaged session does not hold up a study's export."""
    sessions = list_sessions(root, study)
    if not sessions:
        raise UserError(f"no sessions of study {study!r} under {root}")
    rows, step_rows, session_rows, surveys, counted, left_out, skipped = [], [], [], [], [], [], []
    screened: dict[Path, bytes] = {}  # a session's survey.json as the archive holds it
    manifest_sessions, comments_left_out = [], []
    for session in sessions:
        try:
            meta = session.meta()
            log = session.log()
            survey = session.survey()
        except SessionProblem as exc:
            left_out.append((session.folder.name, exc.problem))
            continue
        counted.append(session)
        participant = meta["participant"]
        for e in log.episodes:
            rows.append({"participant": participant, "episode_seed": e["seed"], "success": e["success"],
                         "final_offset_m": e["final_offset"], "shortest_offset_m": e["shortest_offset"],
                         "steps": e["steps"], "reason": e["reason"], "attempt": e["attempt"],
                         "task_time_s": _rounded(e["task_time_s"]), "human_actions": e["human_actions"],
                         "human_active_s": _rounded(e["human_active_s"]), "wait_s": _rounded(e["wait_s"]),
                         "stops_for_human": e["stops_for_human"], "interventions": e["interventions"]})
        for r in log.steps:
            step_rows.append({"participant": participant, "episode_seed": r.seed, "step": r.step,
                              "attempt": r.attempt, "agent": r.agent, "task_time_s": _rounded(r.task_time_s),
                              "human_actions": r.human_actions, "human_active_s": _rounded(r.human_active_s),
                              "wait_s": _rounded(r.wait_s), "stops_for_human": r.stops_for_human,
                              "interventions": r.interventions, "grasped": r.grasped, "refused": r.refused,
                              "distance_m": _rounded(r.distance_m, 4)})
        if log.bad:
            left_out.append((session.folder.name, f"events.jsonl: {len(log.bad)} line(s) not accepted, left out"))
        flagged = []
        if survey:
            exported, flagged = exported_survey(survey)
            surveys.append(exported)
            screened[session.survey_path] = (json.dumps(exported, indent=2) + "\n").encode("utf-8")
            comments_left_out += [(participant, number, held) for number, held in flagged]
        status = session.status(meta)
        session_rows.append(_session_row(meta, status, log, survey, len(flagged)))
        manifest_sessions.append({
            "participant": participant, "status": status, "calibration_hash": meta.get("calibration_hash"),
            "calibration": meta.get("calibration"), "hardware": meta.get("hardware"),
            "attempts": [{k: a.get(k) for k in ("number", "started", "ended", "outcome", "build_version",
                                                 "calibration_hash", "provenance")}
                         for a in meta.get("attempts", [])],
            "provenance_at_creation": meta.get("provenance"),
        })
    try:
        out.mkdir(parents=True, exist_ok=True)
        archive = out / f"{study}.tar.gz"
        tmp = archive.with_name(archive.name + ".tmp")
        try:
            # gzip level 6, not tarfile's 9: frames and .rrd files are compressed already, and 9 takes
            # several times as long for a percent or two
            with tarfile.open(tmp, "w:gz", compresslevel=6) as tar:
                for session in sessions:
                    arcname = f"{study}/{session.folder.name}"
                    replaced = screened.get(session.survey_path)
                    tar.add(session.folder, arcname=arcname,
                            filter=_archived(MAX_LOG_BYTES, skipped,
                                             f"{arcname}/{session.survey_path.name}" if replaced else None))
                    if replaced is not None:
                        info = tarfile.TarInfo(f"{arcname}/{session.survey_path.name}")
                        info.size, info.mtime, info.mode = len(replaced), int(datetime.now().timestamp()), 0o644
                        tar.addfile(info, io.BytesIO(replaced))
            os.replace(tmp, archive)
        finally:
            tmp.unlink(missing_ok=True)
        tables = {}
        for name, columns, table in (("episodes", EPISODE_COLUMNS, rows), ("steps", STEP_COLUMNS, step_rows),
                                     ("sessions", SESSION_COLUMNS, session_rows)):
            tables[name] = out / f"{study}_{name}.csv"
            with open(tables[name], "w", encoding="utf-8", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=list(columns))
                writer.writeheader()
                writer.writerows(table)
        manifest = {"study": study, "exported": _now(), "build_version": build_version(), "provenance": provenance(),
                    "sessions": manifest_sessions,
                    "left_out": [{"participant": p, "problem": why} for p, why in left_out],
                    "comments_left_out": [{"participant": p, "question": q, "held": held}
                                          for p, q, held in comments_left_out]}
        write_json(out / f"{study}_manifest.json", manifest)
        report = study_report(study, counted, rows, surveys, left_out, session_rows, comments_left_out)
        (out / f"{study}_report.md").write_text(report, encoding="utf-8")
    except OSError as exc:
        raise WriteFailed(f"cannot export to {out}: {exc.strerror or exc}") from None
    return {"archive": archive, "csv": tables["episodes"], "steps": tables["steps"], "sessions": tables["sessions"],
            "manifest": out / f"{study}_manifest.json", "report": out / f"{study}_report.md",
            "episodes": len(rows), "left_out": left_out, "not_archived": skipped,
            "comments_left_out": comments_left_out}


def study_report(study: str, sessions: list[Session], rows: list[dict], surveys: list[dict],
                 left_out: list[tuple[str, str]] = (), session_rows: list[dict] = (),
                 comments_left_out: list[tuple[str, int, list[str]]] = ()) -> str:
    fo = [r["final_offset_m"] for r in rows if r["final_offset_m"] is not None]
    sc = [r["steps"] for r in rows if r["steps"] is not None]
    lines = [f"# Study {study}", "",
             f"{len(sessions)} sessions, {len(rows)} episodes, {len(surveys)} surveys.", "",
             "| measure | this study | paper (Section V-C) |", "|---|---|---|",
             f"| mean FO (m) | {np.mean(fo):.3f} |  0.126 |" if fo else "| mean FO (m) | - | 0.126 |",
             f"| mean SC (steps) | {np.mean(sc):.2f} | 4.11 |" if sc else "| mean SC (steps) | - | 4.11 |",
             "", "| question | yes | no |", "|---|---|---|"]
    for i, question in enumerate(SURVEY_QUESTIONS):
        answers = [s["answers"][i]["yes"] for s in surveys if len(s.get("answers", [])) > i]
        yes = 100.0 * sum(answers) / len(answers) if answers else float("nan")
        lines.append(f"| {i + 1}. {question} | {yes:.0f}% | {100 - yes:.0f}% |" if answers
                     else f"| {i + 1}. {question} | - | - |")
    if session_rows:
        header = ("participant", "status", "attempts", "episodes", "successes", "steps", "task time (s)",
                  "human actions", "wait (s)", "stops for the human", "interventions", "calibration", "deri")
        lines += ["", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        for r in session_rows:
            cells = [r["participant"], r["status"], r["attempts"], f"{r['episodes_finished']}/{r['episodes_planned']}",
                     r["successes"], r["steps"], "-" if r["task_time_s"] is None else f"{r['task_time_s']:.1f}",
                     r["human_actions"], "-" if r["wait_s"] is None else f"{r['wait_s']:.1f}", r["stops_for_human"],
                     r["interventions"], f"{r['calibration']} {r['calibration_hash']}".strip() or "-",
                     r["build_version"] or "-"]
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines += ["", ("Task time is on the rig's clock (simulation time in the fake world); only the attempt "
                       "that finished an episode counts.")]
    if comments_left_out:
        lines += ["", "Survey comments left out (they appeared to hold contact details):", ""]
        lines += [f"- {p}, question {q}: {', '.join(held)}" for p, q, held in comments_left_out]
    lines += ["", f"Exported by deri {build_version()}; libraries: "
              + ", ".join(f"{k} {v}" for k, v in provenance()["libraries"].items() if v) + "."]
    if left_out:
        lines += ["", "Not counted, or counted in part (files not accepted):", ""]
        lines += [f"- {participant}: {problem}" for participant, problem in left_out]
    return "\n".join(lines) + "\n"
