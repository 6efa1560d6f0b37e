"""A run as a Rerun recording (rerun-sdk): written to an .rrd file, streamed to a viewer, or both.

Plain data in, entity paths out; what the data means (observations, decisions) is the live view's
(app/control/live_view.py). Entities, all on the timelines that `at` sets:
  world                              the shared world frame (z up): target, box, box path, chosen pull
  world/agent_i                      agent i's base frame (Transform3D from T_world_base)
  world/agent_i/candidates           every candidate pull of the last decision, in the base frame
  world/agent_i/camera               the camera (T_base_cam, pinhole) with rgb, depth, segmentation
  agent_i/maps/{d,s,r,v,p}           the policy's five w x w maps; agent_i/maps/grasp: GPN's map
  human/activity, human/robots_waiting  1 while the human partner acts / the robots wait for their
                                     turn, 0 after (on the clock timeline)
  log                                one line per step, decision, human action and episode end

A viewer that cannot start is one line (`notice`), never an error: the file is written all the same.
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from app.core.errors import UserError

VIEWER_PORT = 9876  # rerun's default: a viewer the user started (`rerun`) listens here
# Segmentation classes (app/perception/segmentation.py: 0 other, 1 rope, 2 box, 3 indicator)
LABEL_CLASSES = ((0, "other", (40, 40, 40)), (1, "rope", (255, 140, 0)), (2, "box", (30, 144, 255)),
                 (3, "indicator", (220, 20, 60)))
REACH_CLASSES = ((0, "not graspable", (0, 0, 0)), (1, "graspable rope", (0, 230, 118)))
CHOSEN_COLOUR = (255, 0, 0)
RUNNING_COLOUR, SET_ASIDE_COLOUR = (255, 215, 0), (128, 128, 128)


def _rerun():
    """rerun, imported when a run asks for a view (it brings pyarrow, about 1 s), with its own log lines
    (a full disk, a viewer gone) kept off the terminal, where an error is one line: its Rust logger reads
    RUST_LOG once, at import. A RUST_LOG the user set is left as it is."""
    if "rerun" in sys.modules:
        return sys.modules["rerun"]
    quiet = "RUST_LOG" not in os.environ
    if quiet:
        os.environ["RUST_LOG"] = "off"
    try:
        import rerun as rr
    finally:
        if quiet:
            del os.environ["RUST_LOG"]
    return rr


def _listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.3):
            return True
    except OSError:
        return False


def _has_display() -> bool:
    if sys.platform != "linux":
        return True  # macOS and Windows always have a desktop to open a window on
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _start_viewer(port: int, wait_s: float = 10.0, settle_s: float = 1.5) -> str | None:
    """Start the Rerun viewer on `port`, detached (it stays open after the run), its own lines kept off
    the terminal; None once it listens and has kept running for `settle_s` (a display it cannot open
    ends it within that), else what went wrong, from its last error line."""
    with tempfile.TemporaryFile() as log:  # the viewer keeps its own copy of the descriptor
        try:
            viewer = subprocess.Popen([_viewer_executable(), "--port", str(port), "--expect-data-soon"],
                                      stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                      env={**os.environ, "RERUN_APP_ONLY": "true"},  # as rerun's own spawn does
                                      start_new_session=True)
        except OSError as exc:
            return exc.strerror or str(exc)
        deadline = time.monotonic() + wait_s
        while viewer.poll() is None and not _listening(port) and time.monotonic() < deadline:
            time.sleep(0.1)
        settled = time.monotonic() + settle_s
        while viewer.poll() is None and time.monotonic() < settled:
            time.sleep(0.1)
        if viewer.poll() is not None:
            log.seek(0)
            lines = [line.strip() for line in log.read().decode("utf-8", "replace").splitlines() if line.strip()]
            errors = [line for line in lines if "error" in line.lower()]
            return "it exited: " + _last_words((errors or lines or ["no output"])[-1])
        if not _listening(port):
            return f"it did not listen on 127.0.0.1:{port} within {wait_s:.0f} s"
        return None


def _last_words(line: str, limit: int = 100) -> str:
    """The end of a viewer's error line, without its escape codes and source locations."""
    line = re.sub(r"\x1b\[[0-9;]*m", "", line)
    line = line.split(": ")[-1] if ": " in line else line
    return line if len(line) <= limit else line[:limit - 3] + "..."


def _viewer_executable() -> str:
    """The `rerun` viewer that ships in the rerun-sdk wheel, next to this interpreter (a venv's bin/
    is not always on PATH, where rerun's spawn looks)."""
    beside = Path(sys.executable).with_name("rerun")
    return str(beside) if beside.exists() else "rerun"


class RerunRecording:
    """One recording stream with its sinks: `rrd` (a file, written as the run goes) and, with `view`,
    a viewer: one already listening on VIEWER_PORT, else one spawned where there is a display."""

    def __init__(self, rrd: Path | None, view: bool, name: str = "deri"):
        rr = _rerun()
        self.rr = rr
        self.rrd = rrd
        self.notice: str | None = None  # the one line to show when --view could not get a viewer
        self.stream = rr.RecordingStream(name)
        self._pinholes: dict[int, tuple] = {}  # per agent the intrinsics last logged: logged again only when they change
        self._reach_classes: set[int] = set()  # agents whose r has its classes
        sinks = []
        if rrd is not None:
            try:
                rrd.parent.mkdir(parents=True, exist_ok=True)
                with open(rrd, "wb"):  # fail here, in one line, rather than in rerun's writer thread
                    pass
            except OSError as exc:
                raise UserError(f"--rrd {rrd}: cannot write there ({exc.strerror or exc})") from None
            sinks.append(rr.FileSink(str(rrd)))
        if view:
            url = self._viewer_url()
            if url is not None:
                sinks.append(rr.GrpcSink(url))
        if sinks:
            self.stream.set_sinks(*sinks)
        self.stream.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._annotations()

    def _viewer_url(self) -> str | None:
        url = f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"
        kept = f"; the view is saved to {self.rrd}" if self.rrd is not None else "; add --rrd FILE to keep it"
        if _listening(VIEWER_PORT):
            return url
        if not _has_display():
            self.notice = (f"--view: no viewer can start here (no display, and none listening on "
                           f"127.0.0.1:{VIEWER_PORT}){kept}")
            return None
        problem = _start_viewer(VIEWER_PORT)
        if problem is not None:
            self.notice = f"--view: the Rerun viewer did not start ({problem}){kept}"
            return None
        return url

    def _annotations(self) -> None:
        """The segmentation's classes for every entity (the camera's labels and the maps' s); r has its own."""
        labels = self.rr.AnnotationContext([(i, name, colour) for i, name, colour in LABEL_CLASSES])
        self.stream.log("/", labels, static=True)

    def layout(self, n_agents: int) -> None:
        """The viewer's default layout: the world from above (box path, candidates, chosen pull) beside
        each agent's camera and maps, the human partner's activity and the log below; the user may
        rearrange it, and the file keeps it."""
        import rerun.blueprint as rrb

        agents = []
        for i in range(n_agents):
            maps = [rrb.Spatial2DView(origin=f"agent_{i}/maps/{m}", name=f"agent {i} {m}") for m in ("p", "s", "r", "d")]
            maps += [rrb.Spatial2DView(origin=f"agent_{i}/maps/grasp", name=f"agent {i} GPN grasp map"),
                     rrb.TensorView(origin=f"agent_{i}/maps/v", name=f"agent {i} v")]
            agents.append(rrb.Vertical(rrb.Spatial2DView(origin=f"world/agent_{i}/camera", name=f"agent {i} camera"),
                                       rrb.Tabs(*maps), name=f"agent {i}"))
        self.stream.send_blueprint(rrb.Blueprint(
            rrb.Vertical(
                rrb.Horizontal(rrb.Spatial3DView(origin="world", name="world: box path, candidates, chosen pull"),
                               *agents),
                rrb.Horizontal(rrb.TimeSeriesView(origin="human", name="human partner (1: acting / waiting)"),
                               rrb.TextLogView(origin="log", name="log")),
                row_shares=[4, 1]),
            rrb.TimePanel(timeline="step")))

    # -- time ---------------------------------------------------------------------------------------

    def at(self, step: int, episode: int, episode_step: int, clock_s: float) -> None:
        """The time of what is logged next: `step` counts over the whole run (one per observation the
        policy decides from), so that every episode has its own stretch of the shared timeline."""
        self.stream.set_time("step", sequence=step)
        self.stream.set_time("episode", sequence=episode)
        self.stream.set_time("episode_step", sequence=episode_step)
        self.stream.set_time("clock", duration=float(clock_s))

    # -- what an agent sees -------------------------------------------------------------------------

    def agent_frame(self, agent: int, T_world_base: np.ndarray, T_base_cam: np.ndarray) -> None:
        """Where agent `agent`'s base and camera are (fixed on a calibrated rig; logged per episode, as the
        fake world places its agents per episode)."""
        rr = self.rr
        base = f"world/agent_{agent}"
        self.stream.log(base, rr.Transform3D(translation=T_world_base[:3, 3], mat3x3=T_world_base[:3, :3]))
        self.stream.log(f"{base}/camera", rr.Transform3D(translation=T_base_cam[:3, 3], mat3x3=T_base_cam[:3, :3]))

    def camera(self, agent: int, rgb: np.ndarray, depth_m: np.ndarray, labels: np.ndarray | None,
               K: np.ndarray) -> None:
        """One frame of agent `agent`'s camera (OpenCV axes: x right, y down, z forward) and its labels."""
        rr = self.rr
        path = f"world/agent_{agent}/camera"
        key = (*np.asarray(K, dtype=float).ravel().tolist(), *rgb.shape[:2])
        if self._pinholes.get(agent) != key:
            self._pinholes[agent] = key
            self.stream.log(path, rr.Pinhole(image_from_camera=K, resolution=[rgb.shape[1], rgb.shape[0]],
                                             camera_xyz=rr.ViewCoordinates.RDF), static=True)
        self.stream.log(f"{path}/rgb", rr.Image(rgb, color_model="RGB").compress(jpeg_quality=85))
        depth_mm = np.clip(np.round(np.nan_to_num(depth_m) * 1000.0), 0, 65535).astype(np.uint16)
        self.stream.log(f"{path}/depth", rr.DepthImage(depth_mm, meter=1000.0))
        if labels is not None:
            self.stream.log(f"{path}/segmentation", rr.SegmentationImage(np.asarray(labels, dtype=np.uint8),
                                                                         opacity=0.5))

    def maps(self, agent: int, d: np.ndarray, s: np.ndarray, r: np.ndarray, v: np.ndarray, p: np.ndarray,
             grasp_probabilities: np.ndarray | None = None, grasp_pixel: np.ndarray | None = None) -> None:
        """The five maps the policy built for agent `agent` (app/perception/maps.py), GPN's grasp map and
        the grasp pixel (row, col)."""
        rr = self.rr
        path = f"agent_{agent}/maps"
        self.stream.log(f"{path}/d", rr.DepthImage(np.asarray(d, dtype=np.float32), meter=1.0))
        self.stream.log(f"{path}/s", rr.SegmentationImage(np.asarray(s, dtype=np.uint8)))
        self.stream.log(f"{path}/r", rr.SegmentationImage(np.asarray(r, dtype=np.uint8)))
        if agent not in self._reach_classes:
            self._reach_classes.add(agent)
            self.stream.log(f"{path}/r", rr.AnnotationContext(list(REACH_CLASSES)), static=True)
        self.stream.log(f"{path}/v", rr.Tensor(np.asarray(v, dtype=np.float32), dim_names=["row", "col"]))
        self.stream.log(f"{path}/p", rr.Image(_unit(p)))
        if grasp_probabilities is not None:
            self.stream.log(f"{path}/grasp", rr.Image(_unit(grasp_probabilities)))
        if grasp_pixel is not None:
            self.stream.log(f"{path}/grasp/chosen", rr.Points2D([_xy(grasp_pixel)], colors=[CHOSEN_COLOUR],
                                                                 radii=[1.0]))

    def srpm_marks(self, agent: int, pulls_rc: np.ndarray, predicted_rc: np.ndarray, running: np.ndarray,
                   chosen: int | None, box_rc: np.ndarray, goal_rc: np.ndarray) -> None:
        """Over agent `agent`'s p (the S-RPM window): every candidate's pull point and predicted box
        position (row, col), the chosen one in red, the box and the subgoal."""
        rr = self.rr
        path = f"agent_{agent}/maps/p"
        colours = _candidate_colours(running, chosen)
        self.stream.log(f"{path}/pulls", rr.Points2D(_xy(pulls_rc), colors=colours, radii=0.6))
        self.stream.log(f"{path}/predicted", rr.Points2D(_xy(predicted_rc), colors=colours, radii=0.8))
        self.stream.log(f"{path}/box_and_goal", rr.Points2D([_xy(box_rc), _xy(goal_rc)], labels=["box", "subgoal"],
                                                            colors=[(0, 255, 0), (255, 255, 255)], radii=1.0))

    # -- what was weighed and chosen ---------------------------------------------------------------

    def candidates(self, agent: int, starts_base: np.ndarray, pulls_base: np.ndarray, scores: np.ndarray,
                   running: np.ndarray, chosen: int | None) -> None:
        """Every candidate pull of agent `agent` (start to pull point, in its base frame), coloured: red the
        chosen one, yellow those in the running, grey those set aside; labelled with the predicted
        box-target distance."""
        rr = self.rr
        strips = [np.stack([a, b]) for a, b in zip(np.asarray(starts_base, float), np.asarray(pulls_base, float))]
        labels = [f"{s:.2f} m" if np.isfinite(s) else "set aside" for s in np.asarray(scores, float)]
        self.stream.log(f"world/agent_{agent}/candidates",
                        rr.LineStrips3D(strips, colors=_candidate_colours(running, chosen), labels=labels,
                                        radii=0.003))

    def no_candidates(self, agent: int) -> None:
        self.stream.log(f"world/agent_{agent}/candidates", self.rr.Clear(recursive=False))

    def predicted_outcomes(self, predicted_world: np.ndarray, running: np.ndarray, chosen: int | None) -> None:
        """Where DPN predicts the box after each candidate (world frame, on the ground)."""
        points = _on_ground(predicted_world)
        self.stream.log("world/predicted_box", self.rr.Points3D(points, colors=_candidate_colours(running, chosen),
                                                                radii=0.012))

    def chosen_pull(self, agent: int, path_world: np.ndarray, label: str) -> None:
        """The pull about to be executed: grasp (or held end), then every waypoint, world frame."""
        self.stream.log("world/chosen_pull", self.rr.LineStrips3D([np.asarray(path_world, float)],
                                                                  colors=[CHOSEN_COLOUR], radii=0.008,
                                                                  labels=[label]))

    # -- the scene seen from above -----------------------------------------------------------------

    def scene(self, target_world: np.ndarray, box_path_world: list) -> None:
        """The target, the box where it is and the path it took this episode (top-down, z = 0)."""
        rr = self.rr
        path = np.array([p for p in box_path_world if np.all(np.isfinite(p))], dtype=float).reshape(-1, 2)
        self.stream.log("world/target", rr.Points3D(_on_ground(target_world), colors=[(0, 255, 0)], radii=0.03,
                                                    labels=["target"]))
        if len(path):
            self.stream.log("world/box", rr.Points3D(_on_ground(path[-1]), colors=[(30, 144, 255)], radii=0.03,
                                                     labels=["box"]))
            self.stream.log("world/box_path", rr.LineStrips3D([_on_ground(path)], colors=[(30, 144, 255)],
                                                              radii=0.006))

    def clear_episode(self) -> None:
        """What belongs to one episode only (its chosen pull, candidates, predictions) off the view."""
        for path in ("world/chosen_pull", "world/predicted_box", "world/box_path"):
            self.stream.log(path, self.rr.Clear(recursive=False))

    # -- the human partner and the log ---------------------------------------------------------------

    def human_activity(self, start_s: float, end_s: float, reasons: list[str]) -> None:
        """One stretch of the human partner's activity on the clock timeline: 1 from start, 0 at its end."""
        rr = self.rr
        self.stream.set_time("clock", duration=float(start_s))
        self.stream.log("human/activity", rr.Scalars([1.0]))
        self.stream.log("log", rr.TextLog(f"human acts ({', '.join(reasons) or 'seen'}) "
                                          f"{start_s:.1f}-{end_s:.1f} s", level="INFO"))
        self.stream.set_time("clock", duration=float(end_s))
        self.stream.log("human/activity", rr.Scalars([0.0]))

    def robots_waiting(self, start_s: float, end_s: float, gave_up: bool) -> None:
        """A wait for the robots' turn on the clock timeline: 1 while waiting, 0 when it ends."""
        rr = self.rr
        self.stream.set_time("clock", duration=float(start_s))
        self.stream.log("human/robots_waiting", rr.Scalars([1.0]))
        self.stream.set_time("clock", duration=float(end_s))
        self.stream.log("human/robots_waiting", rr.Scalars([0.0]))
        self.stream.log("log", rr.TextLog(f"robots waited {end_s - start_s:.1f} s for their turn"
                                          + (", then gave up: the human kept acting" if gave_up else ""),
                                          level="WARN" if gave_up else "INFO"))

    def note(self, text: str, level: str = "INFO") -> None:
        self.stream.log("log", self.rr.TextLog(text, level=level))

    # -- the end -------------------------------------------------------------------------------------

    def close(self) -> str | None:
        """Flush everything to the sinks and finish the file (its footer). None, or the one line that says
        the file is incomplete (its writer stopped: a full disk); a viewer that went away (its window
        closed) is no problem, the file has everything all the same."""
        problem = None
        try:
            self.stream.flush(timeout_sec=5.0)
        except RuntimeError as exc:
            if self.rrd is not None and "grpc" not in str(exc).lower():
                problem = f"--rrd: {self.rrd} is incomplete (rerun's file writer stopped: {exc}; is the disk full?)"
        finally:
            self.stream.disconnect()
        return problem


def _unit(image: np.ndarray) -> np.ndarray:
    """A float map scaled into [0, 1] for display (its largest value 1)."""
    a = np.nan_to_num(np.asarray(image, dtype=np.float32))
    top = float(a.max()) if a.size else 0.0
    return a / top if top > 0 else a


def _xy(rc) -> np.ndarray:
    """(row, col) pixels as rerun's (x, y)."""
    rc = np.asarray(rc, dtype=float)
    return rc[..., ::-1]


def _on_ground(xy) -> np.ndarray:
    xy = np.atleast_2d(np.asarray(xy, dtype=float))[:, :2]
    return np.column_stack([xy, np.zeros(len(xy))])


def _candidate_colours(running: np.ndarray, chosen: int | None) -> np.ndarray:
    running = np.asarray(running, dtype=bool)
    colours = np.where(running[:, None], np.array(RUNNING_COLOUR), np.array(SET_ASIDE_COLOUR)).astype(np.uint8)
    if chosen is not None:
        colours[chosen] = CHOSEN_COLOUR
    return colours.reshape(-1, 3)
