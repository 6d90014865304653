"""recording.rrd read back through Rerun's own reader; the body frame's rotation; a failed recording loses no run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import rerun as rr

import planner_controller as pc
from planner_controller.exits import ExitStatus
from planner_controller.flight import recording, runtime

REPO = Path(__file__).resolve().parent.parent


def mission(fmu: Path) -> dict:
    """A small mission with a global request pair, a local request, an obstacle box and a fine region."""
    return {
        "name": "recorded-mission",
        "environment": {"shape": [6, 4, 2], "obstacles": [[2, 2, 0]],
                        "obstacle_boxes": [{"lo": [3, 2, 0], "hi": [3, 3, 1]}],
                        "fine_regions": [{"cell": [5, 3, 1], "refinement": 2, "obstacles": [[0, 0, 0]]}]},
        "mission": {"formula": "F a & F b", "cycles": 1},
        "requests": {"global": {"a": [[0, 0, 0]], "b": [[4, 0, 1]]},
                     "local": [{"name": "help", "cell": [2, 0, 0], "appear": 0.0}]},
        "vehicle": {"start": [0, 1, 0], "v_max": 0.8},
        "plant": {"fmu": str(fmu)},
        "run": {"duration": 40.0},
    }


def rows_by_entity(path: Path) -> dict[str, int]:
    counts: dict[str, int] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


def static_values(path: Path, entity: str, component: str) -> list:
    """The values of one static component of an entity (e.g. Boxes3D:labels), flattened."""
    found = []
    for chunk in rr.chunk.RrdReader(path).stream():
        if chunk.entity_path == entity and chunk.is_static:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith(component):
                    found += [v for row in batch.column(name).to_pylist() for v in (row or [])]
    return found


@pytest.fixture(scope="module")
def recorded(double_integrator_fmu, tmp_path_factory):
    run = pc.fly(mission(double_integrator_fmu), out=tmp_path_factory.mktemp("runs"), figures=False)
    assert run.status is ExitStatus.GOAL, run.fault
    return run


def test_the_recording_holds_the_world_the_paths_and_the_timelines(recorded):
    path = recorded.folder / "recording.rrd"
    assert recorded.recording == path and recorded.recording_error is None
    assert not (recorded.folder / "recording.rrd.part").exists()
    assert path.stat().st_mode & 0o777 == 0o600  # a run folder's files are private
    counts = rows_by_entity(path)
    ticks = recorded.metrics["ticks"]
    events = (recorded.folder / "events.jsonl").read_text().splitlines()
    replans = [e for e in map(json.loads, events) if e["event"] in ("replan", "mode_switch")]
    visits = [e for e in map(json.loads, events) if "product_state" in e]
    assert counts["/world/z"] == counts["/world/r"] == counts["/tracking/error"] == ticks
    assert counts["/tracking/bound"] == ticks  # an ASR run: a bound at every tick
    assert counts["/world/vehicle"] == ticks + 1  # a transform per tick, and the static axes
    assert counts["/events"] == len(events)
    assert counts["/planner/mode"] == len(replans) > 0
    assert counts["/planner/product_state"] == len(visits) >= 2
    for static in ("/world/paths/z", "/world/paths/r", "/world/obstacles/cells", "/world/obstacles/boxes",
                   "/world/requests/global", "/world/requests/local", "/world/fine_regions",
                   "/world/fine_regions/obstacles"):
        assert counts[static] == 1, static
    assert static_values(path, "/world/requests/global", "labels") == ["a", "b"]
    assert static_values(path, "/world/requests/local", "labels") == ["help"]
    assert len(static_values(path, "/world/obstacles/cells", "centers")) == 1
    box_sizes = static_values(path, "/world/obstacles/boxes", "half_sizes")
    assert [list(map(float, b)) for b in box_sizes] == [[0.5, 1.0, 1.0]]  # cells 3..3, 2..3, 0..1
    assert len(static_values(path, "/world/fine_regions/obstacles", "centers")) == 1


def test_the_recorded_positions_are_the_trace(recorded):
    r = []
    for chunk in rr.chunk.RrdReader(recorded.recording).stream():
        if chunk.entity_path == "/world/r":
            batch = chunk.to_record_batch()
            column = next(n for n in batch.schema.names if n.endswith("positions"))
            r += [row[0] for row in batch.column(column).to_pylist()]
    trace = recorded.trace
    expected = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
    np.testing.assert_allclose(np.array(r), expected, rtol=1e-6, atol=1e-6)  # Rerun stores float32


def rotation_from_math_md(phi: float, theta: float, psi: float) -> np.ndarray:
    """R = Rz(psi) Rx(phi) Ry(theta), written out from the elementary rotations."""
    c, s = np.cos, np.sin
    rz = np.array([[c(psi), -s(psi), 0], [s(psi), c(psi), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(theta), 0, s(theta)], [0, 1, 0], [-s(theta), 0, c(theta)]])
    return rz @ rx @ ry


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """v rotated by the unit quaternion q = (x, y, z, w)."""
    u, w = q[:3], q[3]
    return v + 2 * w * np.cross(u, v) + 2 * np.cross(u, np.cross(u, v))


def test_the_body_frame_is_the_thesis_rotation():
    rng = np.random.default_rng(16)
    angles = rng.uniform(-np.pi, np.pi, size=(200, 3)) * np.array([0.5, 0.5, 1.0])
    quaternions = recording.attitude_quaternions(angles[:, 0], angles[:, 1], angles[:, 2])
    np.testing.assert_allclose(np.linalg.norm(quaternions, axis=1), 1.0)
    for (phi, theta, psi), q in zip(angles, quaternions, strict=True):
        matrix = rotation_from_math_md(phi, theta, psi)
        for axis in np.eye(3):
            np.testing.assert_allclose(rotate(q, axis), matrix @ axis, atol=1e-12)
        c, s = np.cos, np.sin  # MATH.md's R e3, the thrust direction
        r_e3 = [c(psi) * s(theta) + s(psi) * s(phi) * c(theta), s(psi) * s(theta) - c(psi) * s(phi) * c(theta),
                c(phi) * c(theta)]
        np.testing.assert_allclose(rotate(q, np.array([0.0, 0.0, 1.0])), r_e3, atol=1e-12)


def test_a_failed_recording_never_loses_the_run(double_integrator_fmu, tmp_path, monkeypatch, capsys):
    def broken(rec, scenario):
        raise OSError("disk full")

    monkeypatch.setattr(recording, "log_world", broken)  # fails after the .rrd file was opened
    run = pc.fly(mission(double_integrator_fmu), out=tmp_path, figures=False)
    assert run.status is ExitStatus.GOAL and run.recording is None
    assert run.recording_error == "OSError: disk full"
    assert sorted(p.name for p in run.folder.iterdir()) == ["events.jsonl", "messages.msgpack.zst", "metrics.json",
                                                           "scenario.toml", "session.json", "trace.parquet"]
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"planner_controller: {run.folder}: recording.rrd not written (OSError: disk full)"]


def test_no_recording_writes_none(double_integrator_fmu, tmp_path):
    run = pc.fly(mission(double_integrator_fmu), out=tmp_path, figures=False, recording=False)
    assert run.recording is None and not (run.folder / "recording.rrd").exists()


def test_the_live_view_tail_reads_only_complete_lines(tmp_path):
    path = tmp_path / "events.jsonl"
    tail = recording.LineTail(path)
    assert tail.new_lines() == []  # no file yet
    path.write_text("1,2\n3,")
    assert tail.new_lines() == ["1,2"]
    with open(path, "a") as f:
        f.write("4\n5,6\n")
    assert tail.new_lines() == ["3,4", "5,6"]
    assert tail.new_lines() == []


def test_the_live_view_journal_tail_reads_only_complete_blocks(tmp_path):
    """The journal grows a batch per flush; a tail that reads it mid-write sees the complete batches only,
    and the rest once it is there."""
    schema = pa.schema([("t", pa.float64())])
    sink = pa.BufferOutputStream()
    writer = pa.ipc.new_stream(sink, schema)
    for start in (0, 3):
        writer.write_batch(pa.record_batch([pa.array(np.arange(start, start + 3, dtype=float))], schema=schema))
    data = sink.getvalue().to_pybytes()
    path = tmp_path / "trace.journal.arrows"
    tail = recording.JournalTail(path)
    assert tail.new_rows() == {}  # no file yet
    path.write_bytes(data[:-5])  # the second batch cut short
    assert tail.new_rows()["t"].tolist() == [0.0, 1.0, 2.0]
    path.write_bytes(data)
    assert tail.new_rows()["t"].tolist() == [3.0, 4.0, 5.0]
    assert tail.new_rows() == {} and tail.rows == 6


def test_the_live_view_streams_what_the_recording_holds(double_integrator_fmu, tmp_path):
    """--view's stream, sent to a file instead of a viewer: the growing run folder read a few times a second
    ends with the same entities and counts as the recording made after the run."""
    streamed = tmp_path / "live.rrd"
    scenario = pc.load_scenario(mission(double_integrator_fmu))
    live = recording.LiveView(scenario, connect=lambda rec: rec.save(streamed))
    result = runtime.run_route(scenario, tmp_path, figures=False, observer=live)
    live.close(result.folder)
    after = recording.record(result.folder, scenario)
    assert result.status is ExitStatus.GOAL
    assert rows_by_entity(streamed) == rows_by_entity(after)


def test_events_keep_all_but_a_last_line_cut_short(tmp_path):
    path = tmp_path / "events.jsonl"
    path.write_text('{"t": 0.0, "event": "start"}\n{"t": 1.0, "event": "st')
    assert recording.read_events(path) == [{"t": 0.0, "event": "start"}]
    path.write_text('{"t": 0.0, "event": "start"}\nnot json\n{"t": 1.0, "event": "stop"}\n')
    with pytest.raises(ValueError, match=r"events\.jsonl: line 2: not a JSON event"):
        recording.read_events(path)
