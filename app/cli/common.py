"""What every command shares: the one console pair, the output-folder check and the prompts."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, TypeVar

import typer
from rich.console import Console

from app.core.errors import UserError

console = Console()
err_console = Console(stderr=True, soft_wrap=True)  # an error stays one line, however long
T = TypeVar("T")
# Where a command writes when --out is not given: one folder per command under ./runs (ignored by git).
DEFAULT_OUTPUT_ROOT = Path("runs")


def default_out(name: str) -> Path:
    """The folder a command writes to without --out."""
    return DEFAULT_OUTPUT_ROOT / name


def what_it_holds(folder: Path) -> str | None:
    """What a folder holds that no command may clear or write over: a study session, a dataset or
    trained models; None if nothing of the kind."""
    from app.learning.datagen.store import MANIFEST, SHARDS

    if (folder / "session.json").exists():
        return "a study session (session.json)"
    if (folder / MANIFEST).exists() or (folder / SHARDS).is_dir():
        return f"a dataset ({MANIFEST}, {SHARDS}/)"
    models = sorted(p.name for pattern in ("*.pt", "*.onnx") for p in folder.glob(pattern))
    if models:
        return f"trained models ({', '.join(models[:3])}{', ...' if len(models) > 3 else ''})"
    return None


def prepare_out(out: Path, its_session: bool = False) -> Path:
    """Make `out` and check that it can be written; refuse, in one line, a folder that holds a study
    session (but for a session's own run: `its_session`), a dataset or trained models."""
    held = what_it_holds(out) if out.is_dir() else None
    if held is not None and not (its_session and held.startswith("a study session")):
        raise UserError(f"--out {out} holds {held}: choose another folder; nothing was written")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise UserError(f"cannot write to --out {out}: {exc.strerror or exc}") from None
    return out


class EndOfInput(UserError):
    """stdin closed while a question waited for its answer (a non-interactive run, Ctrl-D)."""


def answer_or_end(ask: Callable[[], T], what: str) -> T:
    """`ask()` (a typer prompt or confirm); the end of input is an `EndOfInput` naming `what` was
    asked, not an interruption: typer turns both into Abort, and keeps the EOFError as its context."""
    try:
        return ask()
    except typer.Abort as exc:
        if isinstance(exc.__context__, EOFError):
            raise EndOfInput(f"end of input (stdin is closed) at {what}") from None
        raise
