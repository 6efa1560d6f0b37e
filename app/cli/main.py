"""The `deri` command line: the command groups, and the one place errors become one line and an exit code."""

from __future__ import annotations

import signal
import sys

import typer
from typer import Abort, Exit

# typer 0.29 carries its own copy of click and raises these for bad flags and values.
from typer._click.exceptions import ClickException, UsageError

from app.cli.calibrate import calibrate
from app.cli.common import err_console
from app.cli.datagen import datagen_app
from app.cli.eval import eval_command
from app.cli.hw import hw_app, sim_controller  # ur_rtde loads only inside the commands
from app.cli.maps import maps
from app.cli.perception import perception_eval
from app.cli.report import report_command
from app.cli.run import run
from app.cli.session import session_app
from app.cli.sweep import sweep_command
from app.cli.train import export_onnx, train  # torch loads only inside the commands
from app.core.errors import Fault, UserError

app = typer.Typer(add_completion=False,
                  help="DeRi-IGP: move a box by grasping and pulling its ropes, on UR5e arms or in MuJoCo.")


@app.callback()
def _root() -> None:
    """DeRi-IGP on UR5e arms with RealSense D455 cameras, or in a MuJoCo stand-in world (--fake)."""


app.command("run")(run)
app.add_typer(hw_app, name="hw")
app.command("sim-controller")(sim_controller)
app.add_typer(session_app, name="session")
app.command("eval")(eval_command)
app.command("sweep")(sweep_command)
app.command("report")(report_command)
app.command("maps")(maps)
app.command("perception-eval")(perception_eval)
app.command("train")(train)
app.command("export-onnx")(export_onnx)
app.add_typer(datagen_app, name="datagen")
app.command("calibrate")(calibrate)

INTERRUPTED = 130  # what typer returns, and shells report, for Ctrl-C
# Every signal that ends a process takes Ctrl-C's way out: a closing terminal (SIGHUP), `timeout`,
# systemd or a batch scheduler (SIGTERM), Ctrl-\ (SIGQUIT). The arms are stopped, their scripts
# stopped and the logs and summary written by the same `finally` blocks that a KeyboardInterrupt runs.
# A signal the parent set to be ignored stays ignored: `nohup deri run ...` outlives its terminal.
ENDING_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)
_received: list[int] = []


def _take_the_way_out(signum: int, frame) -> None:
    """The first ending signal interrupts the run; later ones are ignored, so that nothing cuts the
    stopping and the writing of the logs short."""
    if _received:
        return
    _received.append(signum)
    raise KeyboardInterrupt(signal.Signals(signum).name)


def _exit_code(code) -> int | None:
    """128 + the signal's number, as shells report it (130 for Ctrl-C)."""
    return 128 + _received[0] if _received else code


def main() -> None:
    """Entry point: user errors and runtime faults end with one line and a non-zero exit, never a traceback."""
    for ending in ENDING_SIGNALS:
        if signal.getsignal(ending) is not signal.SIG_IGN:
            signal.signal(ending, _take_the_way_out)
    try:
        # Without standalone mode typer raises usage errors to us, and returns the exit code of a
        # Ctrl-C (by then the rig has stopped every arm and the logs are flushed).
        code = app(standalone_mode=False)
    except (UserError, Fault) as exc:  # what is wrong, or what went wrong: one line either way
        err_console.print(f"deri: error: {exc}", markup=False, highlight=False)
        sys.exit(exc.exit_code)
    except UsageError as exc:
        err_console.print(f"deri: error: {exc.format_message()}", markup=False, highlight=False)
        sys.exit(2)
    except ClickException as exc:
        err_console.print(f"deri: error: {exc.format_message()}", markup=False, highlight=False)
        sys.exit(exc.exit_code)
    except Abort as exc:
        if isinstance(exc.__context__, EOFError) and not _received:  # typer's prompts say Abort for both
            err_console.print("deri: error: end of input (stdin is closed) at a prompt; nothing more was asked or "
                              "done, everything logged so far is kept", markup=False, highlight=False)
            sys.exit(1)
        code = INTERRUPTED
    except KeyboardInterrupt:
        code = INTERRUPTED
    except Exit as exc:
        code = exc.exit_code
    if code == INTERRUPTED or _received:
        why = f"interrupted by {signal.Signals(_received[0]).name}" if _received else "interrupted"
        err_console.print(f"deri: {why}; arms stopped, everything logged so far is kept", highlight=False)
        code = _exit_code(INTERRUPTED)
    if isinstance(code, int) and code != 0:
        sys.exit(code)


if __name__ == "__main__":
    main()
