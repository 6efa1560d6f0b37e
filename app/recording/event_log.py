"""Append-only JSON-lines log, flushed per line (and fsynced, for study sessions) so that nothing
logged is lost on any way out; a `kill -9` can cut at most the line being written.

Writing: a write that fails (a full disk, a quota) is a `WriteFailed`, one line naming the file;
`write_json` replaces a file atomically, so a failure or a kill leaves the old file whole and no
half-written one, not even an empty temporary file.

Reading is bounded, because a log may be damaged or hostile: a file must be a regular file under a
size limit (a symlink to /dev/zero or a FIFO is refused without being read), a log line longer than
`MAX_LINE_BYTES` is skipped without being held in memory, and each JSON text is parsed within
app.core.files' bounds (nesting depth, integers Python converts). Every problem is a one-line reason.
"""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path

from app.core.errors import UserError
from app.core.files import parse_json as parse_bounded_json, read_bounded_bytes

MAX_LINE_BYTES = 1 << 20  # a step's event is about 1.5 KB
MAX_LOG_BYTES = 256 << 20  # a 20-step episode logs about 30 KB: some 8000 episodes


class WriteFailed(UserError):
    """A file could not be written (a full disk, a quota, a file size limit, a vanished folder)."""


def _clean(value):
    """JSON has no NaN: write null instead."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item"):  # numpy scalars
        return _clean(value.item())
    return value


def _why(exc: OSError) -> str:
    return exc.strerror or str(exc)


def _last_byte(path: Path) -> bytes:
    with open(path, "rb") as f:
        f.seek(-1, os.SEEK_END)
        return f.read(1)


class EventLog:
    """`stamp`: fields written into every event (a study session's attempt number), so that each
    line says which run of the log it belongs to."""

    def __init__(self, path: Path, fsync: bool = False, stamp: dict | None = None):
        self.path = path
        self.fsync = fsync
        self.stamp = dict(stamp or {})
        self._failed = False
        try:
            cut = path.exists() and path.stat().st_size > 0 and _last_byte(path) != b"\n"
            self._file = open(path, "a", encoding="utf-8")
            if cut:  # a line cut short by a crash stays a line of its own, never glued to the next
                self._file.write("\n")
        except OSError as exc:
            raise WriteFailed(f"cannot write {path}: {_why(exc)}") from None

    def write(self, event: dict) -> None:
        try:
            self._file.write(json.dumps(_clean({**event, **self.stamp})) + "\n")
            self._file.flush()
            if self.fsync:
                os.fsync(self._file.fileno())
        except OSError as exc:
            self._failed = True
            raise WriteFailed(f"cannot write {self.path}: {_why(exc)}") from None

    def close(self) -> None:
        try:
            self._file.close()
        except OSError as exc:  # the rest of a line a full disk refused: already said, if it was
            if not self._failed:
                raise WriteFailed(f"cannot write {self.path}: {_why(exc)}") from None

    def __enter__(self) -> "EventLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_bytes_atomically(path: Path, data: bytes, fsync: bool = True) -> None:
    """Write `data` to `path` through a temporary file and a rename: a crash leaves the old file or
    the new one, never half of one; a failed write leaves no temporary file behind."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            if fsync:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise WriteFailed(f"cannot write {path}: {_why(exc)}") from None
        raise
    if fsync:
        _fsync_folder(path.parent)


def write_json(path: Path, data: dict) -> None:
    """Write atomically: a crash leaves the old file or the new one, never half of one."""
    write_bytes_atomically(path, (json.dumps(_clean(data), indent=2) + "\n").encode("utf-8"))


# --- bounded reading ---------------------------------------------------------------------------------

class Unreadable(ValueError):
    """Why a file or a line is not what we accept: one line, without the file's name."""


def parse_json(text: str):
    """One JSON document within app.core.files' bounds (nesting depth, numbers Python converts);
    `Unreadable` with a one-line reason otherwise."""
    try:
        return parse_bounded_json(text, "JSON")
    except UserError as exc:
        raise Unreadable(str(exc).removeprefix("JSON: ")) from None


def _check_regular(path: Path, limit: int) -> None:
    """A regular file of at most `limit` bytes, or `Unreadable` (FileNotFoundError if absent): a FIFO
    or a device is refused before it is opened, so that reading it can neither block nor run on."""
    try:
        info = os.stat(path)  # follows a symlink: a link to /dev/zero is a character device
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise Unreadable(f"cannot be read ({_why(exc)})") from None
    if not stat.S_ISREG(info.st_mode):
        raise Unreadable("not a regular file")
    if info.st_size > limit:
        raise Unreadable(f"{info.st_size} bytes, more than the {limit} accepted")


def read_json_file(path: Path, limit: int = MAX_LINE_BYTES):
    """A JSON file read within the bounds. FileNotFoundError if absent; `Unreadable` otherwise."""
    _check_regular(path, limit)
    try:
        data = read_bounded_bytes(path, limit, label=path.name)
    except UserError as exc:
        raise Unreadable(str(exc).removeprefix(f"{path.name}: ")) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise Unreadable(f"not UTF-8 text (byte {exc.start})") from None
    return parse_json(text)


def iter_lines(path: Path, limit: int = MAX_LOG_BYTES):
    """(line number, parsed object or `Unreadable`) for every non-blank line of a JSON-lines file,
    holding at most one line of `MAX_LINE_BYTES` in memory; `Unreadable` if the file itself is not
    accepted. Nothing if the file is absent."""
    try:
        _check_regular(path, limit)
        f = open(path, "rb")
    except FileNotFoundError:
        return
    except OSError as exc:
        raise Unreadable(f"cannot be read ({_why(exc)})") from None
    with f:
        number, read = 0, 0
        while read <= limit:
            line = f.readline(MAX_LINE_BYTES + 1)
            if not line:
                return
            number += 1
            read += len(line)
            if len(line) > MAX_LINE_BYTES and not line.endswith(b"\n"):
                while line and not line.endswith(b"\n"):  # skip the rest of it, a piece at a time
                    line = f.readline(MAX_LINE_BYTES + 1)
                    read += len(line)
                yield number, Unreadable(f"longer than the {MAX_LINE_BYTES} bytes a line may have")
                continue
            if not line.strip():
                continue
            try:
                text = line.decode("utf-8")
            except UnicodeDecodeError as exc:
                yield number, Unreadable(f"not UTF-8 text (byte {exc.start})")
                continue
            try:
                yield number, parse_json(text)
            except Unreadable as exc:
                yield number, exc
        raise Unreadable(f"more than the {limit} bytes accepted")


def read_events(path: Path) -> tuple[list[dict], list[tuple[int, str]]]:
    """The log's events, and (line number, problem) for every line that is not a JSON object with
    a type; the log read within the bounds above (a log that is not accepted at all is one problem,
    line 0)."""
    events, bad = [], []
    try:
        for number, event in iter_lines(path):
            if isinstance(event, Unreadable):
                bad.append((number, str(event)))
            elif not isinstance(event, dict) or not isinstance(event.get("type"), str):
                bad.append((number, "not an event object with a type"))
            else:
                events.append(event)
    except Unreadable as exc:
        bad.append((0, str(exc)))
    return events, bad
