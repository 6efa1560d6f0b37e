"""Work spread over a Ray cluster (`--cluster`): the connection, the checks of its nodes, the tasks.

The code travels with the job: Ray's runtime environment ships the driver's `app`, `sim_fakes` and
`calibration` packages (without the shipped checkpoints) to every node, where Ray caches them by content,
so every worker runs exactly the code whose fingerprint decides the outputs; no node needs a checkout or
a shared file system. Models and other inputs travel through Ray's object store (`share_folder`), once
per node. What does not travel is the Python stack (mujoco, torch, ...): every node installs deri's
locked requirements, and `connect` runs a probe on every node and refuses, in one line naming the
difference, a node whose versions or code differ from this machine's.

A task's outputs come back to the driver as values (bytes), which writes them, so the output folder
only needs to exist here. A task whose worker process or node dies is retried by Ray (`max_retries`);
a task that raises is not (the same seed would fail the same way).

Ray is an optional dependency (`pip install deri[cluster]`); it is imported only here, and only
when `--cluster` is given.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import socket
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.core.errors import UserError, one_line
from app.core.provenance import provenance

INSTALL_HINT = "--cluster needs Ray, which is not installed here: pip install 'deri[cluster]'"
DEFAULT_PORT = 6379  # `ray start --head`'s GCS port
CONNECT_TIMEOUT_S = 3.0  # a head that does not accept a TCP connection by then is not there
PROBE_TIMEOUT_S = 300.0  # a probe waits for a worker and the code's first download on its node
MAX_RETRIES = 3  # tries after the first when a task's worker process or node dies
CODE_ROOT = Path(__file__).resolve().parents[2]
CODE_PACKAGES = ("app", "sim_fakes", "calibration")
# Shipped separately (share_folder) and only when a run needs them: 37 MB of checkpoints would otherwise
# travel with every change of a source file.
CODE_EXCLUDES = ["__pycache__/", "*.pyc", "models/"]
LOCAL = "local"


@dataclass(frozen=True)
class SharedFolder:
    """A folder's files in the object store; `materialise` turns it back into a folder on a worker.

    The references sit inside this object so that Ray passes them on as references (it resolves only
    the top-level arguments of a task): a worker fetches the bytes only when its node has no copy yet."""

    digest: str
    names: tuple[str, ...]
    refs: tuple[Any, ...]


def materialise(shared: SharedFolder) -> Path:
    """The shared folder on this node (made once per node: a later task finds it by its digest)."""
    target = Path(tempfile.gettempdir()) / f"deri-shared-{shared.digest[:24]}"
    if target.is_dir():
        return target
    import ray

    staging = Path(tempfile.mkdtemp(prefix=f".{target.name}-", dir=target.parent))
    try:
        for name, data in zip(shared.names, ray.get(list(shared.refs))):
            (staging / name).write_bytes(data)
        try:
            os.rename(staging, target)  # another worker of the node may have been first: theirs is the same
        except OSError:
            pass
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return target


def code_digest(root: Path = CODE_ROOT, packages: tuple[str, ...] = CODE_PACKAGES) -> str:
    """The contents of the shipped sources, as a node sees them."""
    digest = hashlib.sha256()
    for path in sorted(p for package in packages for p in (root / package).rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _probe() -> dict:
    """What a node runs: its versions and the code it imports."""
    import ray

    import app

    return {"node_id": ray.get_runtime_context().get_node_id(), "provenance": provenance(),
            "code": code_digest(Path(app.__file__).resolve().parents[1])}


def _run_task(function: Callable, args: tuple) -> tuple[Any, str, int]:
    """One task on a worker: the function's result, the node it ran on, the worker's process id."""
    import ray

    os.environ.setdefault("OMP_NUM_THREADS", "1")  # one core per task, as one core per --workers process
    return function(*args), ray.get_runtime_context().get_node_id(), os.getpid()


class Tally:
    """Counts per key, kept by a Ray actor (Cluster.tally)."""

    def __init__(self):
        self.counts: dict = {}

    def add(self, key, n: int = 1) -> None:
        self.counts[key] = self.counts.get(key, 0) + n

    def restart(self, key) -> None:
        self.counts[key] = 0

    def read(self) -> dict:
        return dict(self.counts)


@dataclass
class Cluster:
    """A connected Ray cluster (or a local instance) whose nodes passed the probe."""

    address: str
    nodes: dict[str, dict]  # node id -> {"label", "cpus"}
    worker_provenance: dict
    tasks_per_node: Counter = field(default_factory=Counter)
    _remote: Any = None

    @property
    def cpus(self) -> int:
        return int(sum(n["cpus"] for n in self.nodes.values()))

    def header(self) -> str:
        where = "a local Ray instance" if self.address == LOCAL else f"Ray cluster {self.address}"
        return f"{where}: {len(self.nodes)} node(s), {self.cpus} CPU(s)"

    def label(self, node_id: str) -> str:
        return self.nodes.get(node_id, {}).get("label", node_id[:12])

    def provenance(self) -> dict:
        """This machine's code (it travelled with the job) with the workers' Python and libraries."""
        here = provenance()
        return {**here, "python": self.worker_provenance["python"],
                "libraries": self.worker_provenance["libraries"], "ray": _ray_version(),
                "ran_on": "ray cluster"}

    def metadata(self) -> dict:
        """Where the tasks ran: for the outputs' metadata."""
        return {"address": self.address, "nodes": len(self.nodes), "cpus": self.cpus,
                "tasks_per_node": {self.label(n): c for n, c in sorted(self.tasks_per_node.items())}}

    def share_folder(self, folder: Path) -> SharedFolder:
        """The regular files of `folder` (not its subfolders), put into the object store once."""
        import ray

        files = sorted(p for p in Path(folder).iterdir() if p.is_file())
        digest = hashlib.sha256()
        blobs = []
        for path in files:
            data = path.read_bytes()
            digest.update(path.name.encode() + b"\0" + hashlib.sha256(data).digest())
            blobs.append(data)
        return SharedFolder(digest.hexdigest(), tuple(p.name for p in files), tuple(ray.put(b) for b in blobs))

    def tally(self) -> Any:
        """A counter that tasks add to as they go (`tally.add.remote(key, n)`; a retried task starts its
        key again with `tally.restart.remote(key)`), for a progress bar finer than whole tasks."""
        import ray

        return ray.remote(num_cpus=0)(Tally).remote()

    def run(self, function: Callable, argument_lists: Iterable[tuple],
            while_waiting: Callable[[], None] = lambda: None) -> Iterator[tuple[int, Any, str]]:
        """Run `function(*args)` for every args as Ray tasks (one CPU each); yield (position of args,
        result, node label) as tasks finish, calling `while_waiting` about every half second. A task's
        exception is raised here (a UserError as itself); an interrupted run cancels what has not finished."""
        import ray
        from ray.exceptions import RayError, RayTaskError

        pending = {self._remote.remote(function, args): i for i, args in enumerate(argument_lists)}
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                while_waiting()
                for ref in ready:
                    position = pending.pop(ref)
                    try:
                        result, node_id, _pid = ray.get(ref)
                    except RayTaskError as exc:
                        cause = exc.cause
                        if isinstance(cause, UserError):
                            raise UserError(str(cause)) from None
                        raise cause if isinstance(cause, Exception) else exc
                    except RayError as exc:  # retries spent: the node or the worker kept dying
                        raise UserError(f"a task failed on the cluster after {MAX_RETRIES} retries: "
                                        f"{one_line(str(exc), 300)}") from None
                    self.tasks_per_node[node_id] += 1
                    yield position, result, self.label(node_id)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)

    def close(self) -> None:
        import ray

        ray.shutdown()

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ray_version() -> str | None:
    from importlib import metadata

    try:
        return metadata.version("ray")
    except metadata.PackageNotFoundError:
        return None


# Ray's head (its GCS, and Ray Client's server) speaks gRPC, over HTTP/2: sent the client's connection
# preface and an empty SETTINGS frame, it answers with a SETTINGS frame of its own (RFC 9113, 3.4 and
# 6.5: a frame header is 3 bytes of length, 1 of type, 0x4 for SETTINGS). Something else listening there
# (a web server, another service) does not, and Ray itself would wait on it for minutes.
_HTTP2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
_SETTINGS = 4


def check_reachable(address: str) -> None:
    """Refuse, within a few CONNECT_TIMEOUT_S, an address where no gRPC server (a Ray head) answers;
    Ray itself would retry for minutes. A cluster with TLS (RAY_USE_TLS) is left to Ray."""
    target = address.removeprefix("ray://")
    host, _, port = target.rpartition(":") if ":" in target else (target, "", str(DEFAULT_PORT))
    if not port.isdigit():
        raise UserError(f"--cluster {address}: not HOST:PORT, ray://HOST:PORT, auto or local")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S) as connection:
            if os.environ.get("RAY_USE_TLS", "0") in ("0", ""):
                connection.sendall(_HTTP2_PREFACE)
                answer = _receive(connection, 9)
                if len(answer) < 9 or answer[3] != _SETTINGS:
                    why = "something listens there but does not answer as a Ray head"
                    raise UserError(f"--cluster {address}: no Ray head answers there ({why}); check the "
                                    "address and port of `ray start --head` (docs/cluster.md)")
    except OSError as exc:
        why = "no answer" if isinstance(exc, TimeoutError) else (exc.strerror or type(exc).__name__)
        raise UserError(f"--cluster {address}: no Ray head answers there ({why}); start one with "
                        "`ray start --head` (docs/cluster.md)") from None


def _receive(connection: socket.socket, count: int) -> bytes:
    data = b""
    while len(data) < count:
        chunk = connection.recv(count - len(data))
        if not chunk:
            break
        data += chunk
    return data


def connect(address: str, local_cpus: int = 1) -> Cluster:
    """Connect to the Ray cluster at `address` (HOST:PORT, ray://HOST:PORT, auto) or start a local
    instance with `local_cpus` CPUs (`local`); ship the code, probe every node."""
    try:
        import ray
    except ImportError:
        raise UserError(INSTALL_HINT) from None
    from ray.exceptions import RayError

    if address not in (LOCAL, "auto"):
        check_reachable(address)
        if ":" not in address.removeprefix("ray://"):
            address = f"{address}:{DEFAULT_PORT}"
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no reports to the internet from a lab
    runtime_env = {"py_modules": [str(CODE_ROOT / p) for p in CODE_PACKAGES], "excludes": CODE_EXCLUDES}
    options = dict(runtime_env=runtime_env, logging_level=logging.ERROR, log_to_driver=False,
                   configure_logging=True)
    try:
        if address == LOCAL:
            ray.init(num_cpus=local_cpus, include_dashboard=False, **options)
        else:
            ray.init(address=address, **options)
    except (RayError, ConnectionError, RuntimeError, ValueError) as exc:
        if address == "auto" and "Could not find any running Ray instance" in str(exc):
            raise UserError("--cluster auto: this machine has joined no Ray cluster (`ray start --address "
                            "HEAD:6379` joins one); or give the head's HOST:PORT") from None
        raise UserError(f"--cluster {address}: {_first_line(exc)}") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=MAX_RETRIES, retry_exceptions=False)(_run_task)
        nodes = _probe_nodes(address)
        return Cluster(address, {n: {"label": v["label"], "cpus": v["cpus"]} for n, v in nodes.items()},
                       next(iter(nodes.values()))["provenance"], _remote=remote)
    except BaseException:
        ray.shutdown()
        raise


def _probe_nodes(address: str) -> dict[str, dict]:
    """Every live node with CPUs runs the probe; one line naming what differs from this machine."""
    import ray
    from ray.exceptions import GetTimeoutError, RayError
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    alive = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) >= 1]
    if not alive:
        raise UserError(f"--cluster {address}: the cluster has no node with a CPU for tasks")
    probe = ray.remote(num_cpus=1, max_retries=MAX_RETRIES)(_probe)
    refs = {n["NodeID"]: probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False))
            .remote() for n in alive}
    labels = {n["NodeID"]: f"{n['NodeManagerAddress']}/{n['NodeID'][:8]}" for n in alive}
    try:
        answers = dict(zip(refs, ray.get(list(refs.values()), timeout=PROBE_TIMEOUT_S)))
    except GetTimeoutError:
        raise UserError(f"--cluster {address}: a node did not run the version probe within "
                        f"{PROBE_TIMEOUT_S:.0f} s (busy, or it cannot set up the code)") from None
    except RayError as exc:
        raise UserError(f"--cluster {address}: a node cannot run deri's tasks: {_first_line(exc)}") from None
    here, code = provenance(), code_digest()
    nodes = {}
    for node_id, answer in answers.items():
        theirs = answer["provenance"]
        differ = [f"{name} {theirs['libraries'].get(name) or 'missing'} (here {version or 'missing'})"
                  for name, version in here["libraries"].items() if theirs["libraries"].get(name) != version]
        if theirs["python"] != here["python"]:
            differ.insert(0, f"Python {theirs['python']} (here {here['python']})")
        if answer["code"] != code:
            differ.append("the deri code it imports is not this machine's")
        if differ:
            raise UserError(f"--cluster {address}: node {labels[node_id]} has {'; '.join(differ)}: install the "
                            "same versions on every node (pip install -r requirements.lock; docs/cluster.md)")
        resources = next(n for n in alive if n["NodeID"] == node_id)["Resources"]
        nodes[node_id] = {"label": labels[node_id], "cpus": resources.get("CPU", 0), "provenance": theirs}
    return nodes


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return one_line(text.splitlines()[0] if text else text, 400)
