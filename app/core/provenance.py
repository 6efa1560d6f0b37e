"""Which code and which library versions produced an output.

Every file that a later reader must trust (a run's `summary.json`, an evaluation's `eval.json`, the datagen
manifest, checkpoints, session metadata) embeds `provenance()`, so a result can be traced to the commit
(or the installed release) and to the versions of the libraries that shape it: the simulator, the numerics,
the vision stack, the nets' runtimes and the device drivers.

The versions are read from the installed distributions' metadata, never by importing the libraries:
importing torch or pyrealsense2 costs seconds, and a library that fails to import still has a version to
report. The git commit is that of the checkout this module is loaded from; an installed copy (a wheel in
site-packages, outside any checkout or in a folder the checkout ignores, such as its own .venv) has none,
and the distribution's version stands for it. The answer is computed once per process.
"""

from __future__ import annotations

import copy
import functools
import platform
import subprocess
from importlib import metadata
from pathlib import Path

# Distribution names (as `pip list` shows them), not import names: opencv-python-headless is `cv2`.
LIBRARIES = (
    "mujoco",
    "numpy",
    "opencv-python-headless",
    "torch",
    "onnxruntime",
    "ur_rtde",
    "pyrealsense2",
)

_GIT_TIMEOUT_S = 2.0


def provenance() -> dict:
    """{"deri", "git_commit", "git_dirty", "python", "libraries": {distribution: version}}; None where unknown.

    A fresh copy each call (of a result computed once), so a caller may add to it.
    """
    return copy.deepcopy(_collect())


@functools.lru_cache(maxsize=1)
def _collect() -> dict:
    commit, dirty = _git_state(Path(__file__).resolve())
    return {
        "deri": _version("deri"),
        "git_commit": commit,
        "git_dirty": dirty,
        "python": platform.python_version(),
        "libraries": {name: _version(name) for name in LIBRARIES},
    }


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def _git(folder: Path, *args: str) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run(
            ["git", *args], cwd=folder, capture_output=True, text=True, timeout=_GIT_TIMEOUT_S, check=False
        )
    except (OSError, subprocess.SubprocessError):  # no git, or it hung
        return None


def _git_state(module_file: Path) -> tuple[str | None, bool | None]:
    """(HEAD commit, uncommitted changes?) of the checkout holding `module_file`; (None, None) if none does."""
    folder = module_file.parent
    head = _git(folder, "rev-parse", "HEAD")
    if head is None or head.returncode != 0:
        return None, None
    # A folder the repository ignores (a venv inside the checkout) is an installed copy, not the checkout's code.
    ignored = _git(folder, "check-ignore", "-q", "--", module_file.name)
    if ignored is None or ignored.returncode == 0:
        return None, None
    status = _git(folder, "status", "--porcelain")
    dirty = None if status is None or status.returncode != 0 else bool(status.stdout.strip())
    return head.stdout.strip() or None, dirty


def software_version() -> str:
    """The installed deri's version, or "unknown" when it runs from a folder that was never installed.
    Checkpoints compare it: it names the release, not the commit (see `build_version`)."""
    return _version("deri") or "unknown"


def build_version() -> str:
    """The deri that runs, in one word, for records people audit: in a git checkout the release with
    the commit as its local part (PEP 440), `0.1.0+g1261ae7d0c1f` (`.dirty` with uncommitted
    changes); outside one, the installed version; "unknown" for a folder that is neither."""
    record = _collect()
    version = record["deri"] or "unknown"
    if record["git_commit"]:
        version += f"+g{record['git_commit'][:12]}" + (".dirty" if record["git_dirty"] else "")
    return version
