"""A run as a Rerun recording (`recording.rrd` in its folder), and a live Rerun viewer while a run flies.

The recording is made from the run folder's files after the run (the trace, events.jsonl and the scenario),
so the 200 Hz loop pays nothing for it; the live view (`--view`) tails the trace's journal and events.jsonl
from another thread as the run flushes them (the trace once a simulated second), and logs them with the same
functions. Entities,
on the timeline `sim_time` (s of simulated time):

- `world/obstacles/cells`, `world/obstacles/boxes`: the obstacle cells and `obstacle_boxes` (static);
- `world/requests/global`, `world/requests/local`: the request cells, labelled with their names (static);
- `world/fine_regions`, `world/fine_regions/obstacles`: the fine-resolution cells and their fine obstacles;
- `world/z`, `world/r`: the kinematic model's and the vehicle's positions per tick; `world/paths/z` and
  `world/paths/r`: the same as whole 3D line strips (written once the run is over);
- `world/vehicle`: the body frame, a transform per tick (translation r, rotation R = Rz(psi) Rx(phi) Ry(theta),
  MATH.md's Z-X-Y convention), drawn as axes;
- `tracking/error`, `tracking/bound`: |r - z| and the bound 2 v_max / k of the route flown (ASR only);
- `planner/mode` (each replan's and mode switch's planner mode), `planner/product_state` (at each request
  visit) and `events` (every line of events.jsonl), as text logs.

rerun-sdk is imported only here, and only when a recording is made.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
import pyarrow as pa

from planner_controller.flight.runlog import FILE_MODE, TRACE_JOURNAL, RunLogError, journal_batches, read_trace
from planner_controller.scenario import Scenario

RECORDING_FILE = "recording.rrd"
APPLICATION_ID = "quadrotor_hybrid"
TIMELINE = "sim_time"
AXIS_LENGTH = 0.4  # m, length of the body frame's drawn axes
LIVE_PERIOD_S = 0.25  # s between two reads of the growing run folder by the live view
FLUSH_TIMEOUT_S = 5.0  # s the live view waits for the viewer to take the last of the run
MODE_EVENTS = ("replan", "mode_switch")
OBSTACLE_COLOR = (128, 128, 128, 80)
GLOBAL_COLOR = (44, 160, 44, 160)
LOCAL_COLOR = (23, 190, 207, 160)
FINE_COLOR = (212, 160, 23, 200)


def _quaternion(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotations by `angle` (rad, N) about a principal axis, as quaternions (N x 4, x y z w)."""
    q = np.zeros((len(angle), 4))
    q[:, axis] = np.sin(angle / 2)
    q[:, 3] = np.cos(angle / 2)
    return q


def _product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Hamilton products a b of two arrays of quaternions (x y z w)."""
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.column_stack([aw * bx + ax * bw + ay * bz - az * by,
                            aw * by - ax * bz + ay * bw + az * bx,
                            aw * bz + ax * by - ay * bx + az * bw,
                            aw * bw - ax * bx - ay * by - az * bz])


def attitude_quaternions(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """Body-to-world rotations R = Rz(psi) Rx(phi) Ry(theta) (rad; MATH.md "Conventions") as unit quaternions
    (N x 4, x y z w, Rerun's order)."""
    phi, theta, psi = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (phi, theta, psi))
    return _product(_product(_quaternion(2, psi), _quaternion(0, phi)), _quaternion(1, theta))


def _cell_boxes(cells: Iterable, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres and half sizes (m) of cells of edge h."""
    centres = (np.array(list(cells), dtype=float).reshape(-1, 3) + 0.5) * h
    return centres, np.full_like(centres, h / 2)


def log_world(rec, scenario: Scenario) -> None:
    """The environment as static boxes: obstacles, obstacle boxes, labelled requests, fine regions."""
    import rerun as rr

    env = scenario.environment
    h = env.cell_size
    centres, half = _cell_boxes(env.obstacles, h)
    rec.log("world/obstacles/cells", rr.Boxes3D(centers=centres, half_sizes=half, colors=OBSTACLE_COLOR,
                                                fill_mode="solid"), static=True)
    lo = np.array([box.lo for box in env.obstacle_boxes], dtype=float).reshape(-1, 3) * h
    hi = (np.array([box.hi for box in env.obstacle_boxes], dtype=float).reshape(-1, 3) + 1.0) * h
    rec.log("world/obstacles/boxes", rr.Boxes3D(centers=(lo + hi) / 2, half_sizes=(hi - lo) / 2,
                                                colors=OBSTACLE_COLOR, fill_mode="solid"), static=True)
    named = sorted((name, cell) for name, cells in env.global_requests.items() for cell in cells)
    centres, half = _cell_boxes([cell for _, cell in named], h)
    rec.log("world/requests/global", rr.Boxes3D(centers=centres, half_sizes=half, labels=[n for n, _ in named],
                                                colors=GLOBAL_COLOR), static=True)
    centres, half = _cell_boxes([req.cell for req in env.local_requests], h)
    rec.log("world/requests/local", rr.Boxes3D(centers=centres, half_sizes=half, colors=LOCAL_COLOR,
                                               labels=[req.name for req in env.local_requests]), static=True)
    centres, half = _cell_boxes([region.cell for region in env.fine_regions], h)
    rec.log("world/fine_regions", rr.Boxes3D(centers=centres, half_sizes=half, colors=FINE_COLOR), static=True)
    fine = [(c, h / region.refinement) for region in env.fine_regions for c in region.obstacle_cells()]
    centres = np.array([(np.array(c) + 0.5) * size for c, size in fine], dtype=float).reshape(-1, 3)
    half = np.array([[size / 2] * 3 for _, size in fine], dtype=float).reshape(-1, 3)
    rec.log("world/fine_regions/obstacles", rr.Boxes3D(centers=centres, half_sizes=half, colors=FINE_COLOR,
                                                       fill_mode="solid"), static=True)
    rec.log("world/vehicle", rr.TransformAxes3D(AXIS_LENGTH), static=True)


def _positions(trace: Mapping[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([trace[f"{prefix}_x"], trace[f"{prefix}_y"], trace[f"{prefix}_z"]])


def log_trace(rec, trace: Mapping[str, np.ndarray]) -> None:
    """Trace rows (read_trace's columns) on the sim_time timeline: z, r, the body frame, error and bound."""
    import rerun as rr

    t = trace["t"]
    if not len(t):
        return
    times = [rr.TimeColumn(TIMELINE, duration=t)]
    r = _positions(trace, "r")
    rec.send_columns("world/z", indexes=times, columns=rr.Points3D.columns(positions=_positions(trace, "z")))
    rec.send_columns("world/r", indexes=times, columns=rr.Points3D.columns(positions=r))
    rotation = attitude_quaternions(trace["phi"], trace["theta"], trace["psi"])
    rec.send_columns("world/vehicle", indexes=times,
                     columns=rr.Transform3D.columns(translation=r, quaternion=rotation))
    rec.send_columns("tracking/error", indexes=times, columns=rr.Scalars.columns(scalars=trace["error"]))
    known = ~np.isnan(trace["bound"])  # a PD run has no bound
    if known.any():
        rec.send_columns("tracking/bound", indexes=[rr.TimeColumn(TIMELINE, duration=t[known])],
                         columns=rr.Scalars.columns(scalars=trace["bound"][known]))


def log_paths(rec, trace: Mapping[str, np.ndarray]) -> None:
    """z and r of the whole run as static 3D line strips."""
    import rerun as rr

    for name, color in (("z", (0, 160, 0)), ("r", (220, 0, 0))):
        rec.log(f"world/paths/{name}", rr.LineStrips3D([_positions(trace, name)], colors=[color]), static=True)


def log_events(rec, events: Iterable[Mapping[str, Any]]) -> None:
    """Each event as a text log at its time; planner modes and product states on their own entities."""
    import rerun as rr

    for event in events:
        rec.set_time(TIMELINE, duration=float(event.get("t") or 0.0))
        fields = {k: v for k, v in event.items() if k not in ("t", "event")}
        rec.log("events", rr.TextLog(f"{event.get('event')} {json.dumps(fields)}"))
        if event.get("event") in MODE_EVENTS and "mode" in event:
            rec.log("planner/mode", rr.TextLog(str(event["mode"])))
        if "product_state" in event:
            rec.log("planner/product_state", rr.TextLog(json.dumps(event["product_state"])))


def read_events(path: Path) -> list[dict[str, Any]]:
    """events.jsonl as dictionaries; a last line cut short (a run that died mid-write) is left out."""
    lines = path.read_text().splitlines()
    events = []
    for number, line in enumerate(lines, 1):
        try:
            events.append(json.loads(line))
        except json.JSONDecodeError as exc:
            if number < len(lines):  # events are flushed one by one: only the last can be cut short
                raise ValueError(f"{path}: line {number}: not a JSON event ({exc})") from None
    return events


def record(folder: Path, scenario: Scenario, path: Path | None = None) -> Path:
    """Write the run folder's recording (default folder/recording.rrd) from its files; returns its path.
    Written beside and renamed into place, so a failure leaves no half file under the final name."""
    import rerun as rr

    path = path or folder / RECORDING_FILE
    partial = path.with_name(path.name + ".part")
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=folder.name, send_properties=False)
    try:
        rec.save(partial)
        trace = read_trace(folder)
        log_world(rec, scenario)
        log_trace(rec, trace)
        if len(trace["t"]):
            log_paths(rec, trace)
        log_events(rec, read_events(folder / "events.jsonl"))
        rec.flush()
    except BaseException:
        rec.disconnect()
        partial.unlink(missing_ok=True)
        raise
    rec.disconnect()
    os.chmod(partial, FILE_MODE)  # rerun creates it with the default mode; a run folder's files are private
    partial.replace(path)
    return path


class LineTail:
    """The complete lines appended to a growing text file since the last call."""

    def __init__(self, path: Path):
        self.path = path
        self.offset = 0

    def new_lines(self) -> list[str]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                chunk = f.read()
        except FileNotFoundError:
            return []
        end = chunk.rfind(b"\n") + 1
        self.offset += end
        return chunk[:end].decode("utf-8").splitlines()


class JournalTail:
    """The trace rows a flying run has flushed to its journal (runlog.TRACE_JOURNAL) since the last call, as
    read_trace's columns; `rows` counts those returned so far."""

    def __init__(self, path: Path):
        self.path = path
        self.offset = 0  # bytes of the journal read
        self.schema: pa.Schema | None = None
        self.rows = 0

    def new_rows(self) -> dict[str, np.ndarray]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                chunk = f.read()
        except FileNotFoundError:  # not made yet, or removed once the run closed its trace
            return {}
        try:
            batches, end, self.schema = journal_batches(chunk, self.schema)
        except RunLogError:  # not even the schema is written yet
            return {}
        self.offset += end
        if not batches:
            return {}
        table = pa.Table.from_batches(batches, schema=self.schema)
        self.rows += table.num_rows
        return {name: table.column(name).to_numpy() for name in table.column_names}


@dataclass
class Viewer:
    """A Rerun viewer process started here, and the file its messages go to (a file, not a pipe: a viewer
    that logs a lot never blocks on it)."""

    process: subprocess.Popen
    log: IO[bytes]

    def failure(self) -> str | None:
        """Why the viewer has exited, if it exited with an error: its last error line."""
        if self.process.poll() in (None, 0):
            return None
        self.log.seek(0)
        lines = self.log.read().decode(errors="replace").strip().splitlines()
        errors = [line for line in lines if "error" in line.lower()] or lines or ["no output"]
        return f"the viewer exited with code {self.process.returncode}: {errors[-1].strip()}"


def spawn_viewer(rec) -> Viewer:
    """Start a Rerun viewer listening on loopback only, on a free port, and stream `rec` to it.

    The viewer is the `rerun` program that rerun-sdk installs beside this interpreter (a virtual environment's
    bin/ need not be on PATH), else the one on PATH. It is a process of its own that outlives the run.
    """
    here = str(Path(sys.executable).parent)
    program = shutil.which("rerun", path=here) or shutil.which("rerun")
    if program is None:
        raise RuntimeError("no Rerun viewer program `rerun` found (rerun-sdk installs it)")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    log = tempfile.TemporaryFile()  # noqa: SIM115 (kept open for the viewer's life; closed with it)
    process = subprocess.Popen([program, "--bind", "127.0.0.1", "--port", str(port)], stdin=subprocess.DEVNULL,
                               stdout=subprocess.DEVNULL, stderr=log, start_new_session=True)
    rec.connect_grpc(f"rerun+http://127.0.0.1:{port}/proxy")
    return Viewer(process, log)


class LiveView:
    """A run observer that opens a Rerun viewer (a process of its own) and streams the run to it as the run
    folder grows: the world at once, then the trace and events a few times a second.

    connect: where the stream goes (default: spawn_viewer, a viewer on this machine); e.g.
    `lambda rec: rec.save(path)` streams to a file, `lambda rec: rec.connect_grpc(url)` to a running viewer.
    """

    def __init__(self, scenario: Scenario, connect: Callable[[Any], Viewer | None] | None = None):
        import rerun as rr

        self.scenario = scenario
        self.rec = rr.RecordingStream(APPLICATION_ID, send_properties=False)
        self.viewer = (connect or spawn_viewer)(self.rec)  # the viewer's process, if this one started it
        log_world(self.rec, scenario)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._tails: tuple[JournalTail, LineTail] | None = None

    def started(self, run) -> None:
        folder = run.log.folder
        self._tails = (JournalTail(folder / TRACE_JOURNAL), LineTail(folder / "events.jsonl"))
        self._thread = threading.Thread(target=self._follow, name="rerun-live-view", daemon=True)
        self._thread.start()

    def _follow(self) -> None:
        while not self._stop.wait(LIVE_PERIOD_S):
            self._pull()

    def _pull(self) -> None:
        trace, events = self._tails
        rows = trace.new_rows()
        if rows:
            log_trace(self.rec, rows)
        log_events(self.rec, [json.loads(line) for line in events.new_lines()])

    def stopped(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()

    def close(self, folder: Path) -> None:
        """After the run: what the run flushed last, and the whole paths. Raises RuntimeError, one line, if
        the viewer this view started has exited with an error (e.g. no display to open a window on)."""
        failure = self.viewer.failure() if self.viewer is not None else None
        if failure is not None:
            self.rec.disconnect()
            raise RuntimeError(failure)
        if self._tails is not None:
            self._pull()
            trace = read_trace(folder)  # the rows after the last flush are in the closed trace only
            log_trace(self.rec, {name: column[self._tails[0].rows:] for name, column in trace.items()})
            if len(trace["t"]):
                log_paths(self.rec, trace)
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self.rec.disconnect()
