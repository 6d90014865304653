"""Fixed routes flown end to end: controller process code, UDP, the plant process, the FMU, the run folder."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest

from planner_controller.exits import ExitStatus
from planner_controller.flight import replay, runtime
from planner_controller.flight.runlog import read_trace
from protocol import LOST_S, new_key
from tests.routes import BOUND_GAINS, BOUND_SPEEDS, ROUTES, bound_routes, route, with_speed


def test_ten_appendix_routes_exist():
    assert len(ROUTES) == 10


def test_the_bound_grid_flies_every_route_twice():
    flown = Counter(p for v in BOUND_SPEEDS for k in BOUND_GAINS for p in bound_routes(v, k))
    assert set(flown) == set(ROUTES) and set(flown.values()) == {2}


@pytest.mark.parametrize("k", BOUND_GAINS)
@pytest.mark.parametrize("v_max", BOUND_SPEEDS)
def test_asr_bound_is_a_theorem_on_the_double_integrator(di_plant, tmp_path, v_max, k):
    """|r - z| <= 2 v_max / k on r'' = u_a: a violation here is a bug (MATH.md)."""
    for path in bound_routes(v_max, k):
        result = runtime.run_route(with_speed(path, v_max, "asr", k), tmp_path, plant=di_plant, figures=False)
        m = result.metrics
        assert result.status is ExitStatus.GOAL, (path.name, result.status, result.fault)
        assert m["fmu"]["model_name"] == "double_integrator"
        assert m["bound_m"] == pytest.approx(2 * v_max / k)
        assert not m["bound_violated"], (path.name, m["max_tracking_error_m"], m["bound_m"])


@pytest.mark.parametrize("kind", ["asr", "pd"])
@pytest.mark.parametrize("pattern", ["l_turn", "spiral"])
def test_quadrotor_completes_l_turn_and_spiral_at_06(quad_plant, tmp_path, kind, pattern):
    result = runtime.run_route(with_speed(route(pattern), 0.6, kind), tmp_path, plant=quad_plant, figures=False)
    assert result.status is ExitStatus.GOAL, result.fault
    assert result.metrics["completed"] is True
    assert result.metrics["controller"] == kind
    assert not result.metrics["collided"]


def test_lockstep_runs_are_identical_and_replay_bit_for_bit(quadrotor_fmu, double_integrator_fmu, tmp_path):
    scenario = with_speed(route("l_turn"), 0.9)
    first = runtime.run_route(scenario, tmp_path / "a")
    second = runtime.run_route(scenario, tmp_path / "b")
    assert first.status is ExitStatus.GOAL
    assert (first.folder / "trace.parquet").read_bytes() == (second.folder / "trace.parquet").read_bytes()
    for name in ("trajectory_3d.png", "trajectory_xy.png", "tracking_error.png", "scenario.toml", "events.jsonl"):
        assert (first.folder / name).is_file(), name
    events = [json.loads(line)["event"] for line in (first.folder / "events.jsonl").read_text().splitlines()]
    assert events[0] == "start" and events[-1] == "stop" and "enter_cell" in events

    folder, same = replay.replay(first.folder)
    assert same["identical"] is True
    assert same["max_position_difference_m"] == 0.0
    assert (folder / "trace.parquet").is_file() and (folder / "position_difference.png").is_file()

    _, other = replay.replay(first.folder, double_integrator_fmu)
    assert other["identical"] is False
    # open loop, the double integrator has no attitude lag: it runs ahead of the quadrotor's recorded path
    assert 0.01 < other["max_position_difference_m"] < 2.0
    assert 0.0 < other["rms_position_difference_m"] <= other["max_position_difference_m"]


def test_realtime_run_completes_and_records_lateness(tmp_path):
    scenario = with_speed(route("straight"), 1.4)
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=5.0, mode="realtime"))
    result = runtime.run_route(scenario, tmp_path, figures=False)
    m = json.loads((result.folder / "metrics.json").read_text())
    assert result.fault is None
    assert m["mode"] == "realtime"
    assert m["sim_time_s"] == pytest.approx(5.0, abs=0.01)
    assert m["lateness_p99_ms"] is not None and m["lateness_p99_ms"] >= 0.0
    assert m["ticks"] == pytest.approx(1000, abs=2)


def key_file(folder: Path) -> tuple[Path, bytes]:
    """A fresh link key in a 0600 file."""
    key = new_key()
    path = folder / "link.key"
    path.write_bytes(key)
    path.chmod(0o600)
    return path, key


def test_killing_the_plant_is_a_fault_with_partial_results(quadrotor_fmu, tmp_path):
    path, key = key_file(tmp_path)
    plant = runtime.PlantProcess(quadrotor_fmu, "lockstep", key=key)
    host, port = plant.start()
    out = tmp_path / "runs"
    controller = subprocess.Popen(
        [sys.executable, "-m", "planner_controller", "run", str(route("spiral")), "--plant", f"{host}:{port}",
         "--out", str(out), "--key", str(path)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline:  # wait until the run has really started flying
            traces = list(out.glob("*/trace.journal.arrows"))
            if traces and traces[0].stat().st_size > 4096:
                break
            assert controller.poll() is None, controller.communicate()
            time.sleep(0.01)  # polling a condition (the file), not a stand-in for synchronisation
        os.kill(plant.proc.pid, signal.SIGKILL)
        _, stderr = controller.communicate(timeout=30)
    finally:
        plant.stop()
        if controller.poll() is None:
            controller.kill()
            controller.communicate()
    assert controller.returncode == 3
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "plant lost: no answer to COMMAND" in lines[0]
    # event order, not speed: the controller gave up only after LOST_S without an answer (that it gives up at
    # LOST_S of its clock is tests/test_transport.py's test on an injected clock)
    waited = float(lines[0].split("after ")[1].split(" s")[0])
    assert waited >= LOST_S
    folder = traces[0].parent
    metrics = json.loads((folder / "metrics.json").read_text())
    assert metrics["completed"] is False and metrics["status"] == "plant_lost"
    assert metrics["link"]["authenticated"] is True and metrics["link"]["resent"] >= 1
    assert len(read_trace(folder)["t"]) > 0
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    assert any(e["event"] == "fault" for e in events)


def test_bad_scenario_is_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[environment]\nshape = [4, 4, 4]\n[route]\ncells = [[0, 0, 0], [2, 0, 0]]\n')
    proc = subprocess.run([sys.executable, "-m", "planner_controller", "run", str(bad), "--out", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.toml" in lines[0] and "route.cells[1]" in lines[0]


@pytest.mark.parametrize(
    ("case", "expected"),
    [("plant_host", "cannot talk to a plant at nosuchhost.invalid:4000"),
     ("not_an_fmu", "not a readable FMU"),
     ("unknown_parameter", "plant refused the session"),
     ("out_dir", "Not a directory")])
def test_bad_run_input_is_one_line_and_exit_2(tmp_path, case, expected):
    route_file = route("straight")
    args = [sys.executable, "-m", "planner_controller", "run"]
    if case == "plant_host":
        args += [str(route_file), "--plant", "nosuchhost.invalid:4000", "--out", str(tmp_path)]
    elif case == "not_an_fmu":
        bogus = tmp_path / "bogus.fmu"
        bogus.write_text("not a zip")
        args += [str(route_file), "--fmu", str(bogus), "--out", str(tmp_path)]
    elif case == "unknown_parameter":
        scenario = tmp_path / "s.toml"
        scenario.write_text(route_file.read_text() + "\n[plant]\nparameters = { wingspan = 1.0 }\n")
        args += [str(scenario), "--out", str(tmp_path)]
    else:
        (tmp_path / "file").write_text("")
        args += [str(route_file), "--out", str(tmp_path / "file" / "runs")]
    proc = subprocess.run(args, capture_output=True, text=True)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0]
