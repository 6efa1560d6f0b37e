"""provenance(): the checkout's commit, the library versions from metadata, nothing outside a checkout."""

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.core import provenance as provenance_module
from app.core.provenance import LIBRARIES, provenance

CHECKOUT = Path(__file__).resolve().parents[2]


def _git_head(folder: Path) -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], check=False, cwd=folder, capture_output=True, text=True, timeout=5
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def _load_copy(folder: Path):
    """The module file copied into `folder` and imported from there, apart from the app package."""
    target = folder / "provenance_copy.py"
    shutil.copy(provenance_module.__file__, target)
    spec = importlib.util.spec_from_file_location("provenance_copy", target)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_commit_is_the_checkouts_head():
    head = _git_head(CHECKOUT)
    if head is None:
        pytest.skip("the tests do not run from a git checkout")
    if not Path(provenance_module.__file__).resolve().is_relative_to(CHECKOUT):
        pytest.skip("app is imported from an installed copy, not from this checkout")
    record = provenance()
    assert record["git_commit"] == head
    assert isinstance(record["git_dirty"], bool)


def test_every_library_is_recorded_with_its_installed_version():
    record = provenance()
    assert set(record["libraries"]) == set(LIBRARIES)
    assert record["libraries"]["numpy"] == np.__version__
    assert record["python"] == ".".join(map(str, sys.version_info[:3]))


def test_callers_get_their_own_copy():
    provenance()["libraries"]["numpy"] = "changed"
    assert provenance()["libraries"]["numpy"] == np.__version__


def test_no_commit_outside_a_git_checkout(tmp_path, monkeypatch):
    code = tmp_path / "code"
    code.mkdir()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    for var in ("GIT_DIR", "GIT_WORK_TREE"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))
    monkeypatch.chdir(elsewhere)
    record = _load_copy(code).provenance()
    assert record["git_commit"] is None
    assert record["git_dirty"] is None
    assert record["libraries"]["numpy"] == np.__version__


def test_no_commit_for_a_copy_the_checkout_ignores(tmp_path):
    """A venv inside a checkout (.venv is ignored) holds an installed copy, not the checkout's code."""
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True, timeout=10)
    (tmp_path / ".gitignore").write_text("venv/\n")
    ident = ["-c", "user.name=t", "-c", "user.email=t@t"]
    subprocess.run(["git", *ident, "-C", str(tmp_path), "add", ".gitignore"], check=True, timeout=10)
    subprocess.run(["git", *ident, "-C", str(tmp_path), "commit", "-q", "-m", "x"], check=True, timeout=10)
    installed = tmp_path / "venv" / "site-packages"
    installed.mkdir(parents=True)
    assert _load_copy(installed).provenance()["git_commit"] is None
    assert _load_copy(tmp_path).provenance()["git_commit"] == _git_head(tmp_path)


def test_reads_versions_without_importing_the_libraries(tmp_path):
    script = (
        "import importlib.util, sys\n"
        f"spec = importlib.util.spec_from_file_location('p', {provenance_module.__file__!r})\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m); m.provenance()\n"
        "heavy = {'torch', 'mujoco', 'cv2', 'onnxruntime', 'rtde_control', 'rtde_receive', 'pyrealsense2', 'numpy'}\n"
        "print(sorted(heavy & set(sys.modules)))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", script],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=tmp_path,
        env={**os.environ, "PYTHONPATH": ""},
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_build_version_is_the_release_with_the_commit_and_the_release_alone_outside_a_checkout(tmp_path):
    """What a study session records as the code that ran; software_version (which checkpoints compare)
    stays the release."""
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True, timeout=10)
    ident = ["-c", "user.name=t", "-c", "user.email=t@t"]
    (tmp_path / "tracked.txt").write_text("x\n")
    subprocess.run(["git", *ident, "-C", str(tmp_path), "add", "tracked.txt"], check=True, timeout=10)
    subprocess.run(["git", *ident, "-C", str(tmp_path), "commit", "-q", "-m", "x"], check=True, timeout=10)
    copy = _load_copy(tmp_path)  # the copied module file is untracked: the tree is dirty
    release = copy.software_version()
    assert copy.build_version() == f"{release}+g{_git_head(tmp_path)[:12]}.dirty"
    outside = tmp_path / "venv"
    outside.mkdir()
    (tmp_path / ".gitignore").write_text("venv/\n")
    assert _load_copy(outside).build_version() == release
