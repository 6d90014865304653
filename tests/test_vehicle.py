"""One vehicle tick for every clock (planner_controller/control/vehicle.py): a planner failure stops the run on the
next tick, lockstep, realtime and tuning give the same commands for the same states, and the planner's
period is seconds whatever dt is."""

from __future__ import annotations

import dataclasses
import json
import math
import threading
from pathlib import Path

import numpy as np
import pytest

from planner_controller import cli
from planner_controller.control.controller import FixedRoute, RouteFollower
from planner_controller.control.vehicle import ClockedPlanner, Vehicle, planner_ticks
from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.flight.planner_thread import PlannerThread
from planner_controller.flight.runlog import read_trace
from planner_controller.scenario import ScenarioError, load
from planner_controller.studies import tune

REPO = Path(__file__).resolve().parent.parent
STRAIGHT = REPO / "scenarios" / "routes" / "01_straight.toml"
L_TURN = REPO / "scenarios" / "routes" / "02_l_turn.toml"


class PlannerFailure(RuntimeError):
    """What the injected planner raises."""


class Recording:
    """A scenario's own planner, the simulated time of each update recorded; it raises on update `fail_at`
    (1-based) if given."""

    def __init__(self, planner, fail_at: int | None = None):
        self.planner = planner
        self.fail_at = fail_at
        self.turns: list[float] = []  # s, t of every update
        self.lock = threading.Lock()

    def update(self, t, z, r):
        with self.lock:
            self.turns.append(t)
            if self.fail_at is not None and len(self.turns) >= self.fail_at:
                raise PlannerFailure(f"injected failure at t = {t:g} s")
        return self.planner.update(t, z, r)

    def __getattr__(self, name):
        return getattr(self.planner, name)


def scenario_at(path: Path, **run):
    s = load(path)
    return dataclasses.replace(s, run=dataclasses.replace(s.run, **run))


def events(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


@pytest.mark.parametrize("fail_at", [1, 4])
def test_a_planner_exception_stops_a_lockstep_run_on_that_tick_with_its_files(di_plant, tmp_path, fail_at):
    scenario = scenario_at(L_TURN, duration=60.0)
    planner = Recording(runtime.make_planner(scenario), fail_at)
    result = runtime.run_route(scenario, tmp_path, plant=di_plant, figures=False, planner=planner)
    assert result.status is ExitStatus.PLANNER_ERROR
    assert "PlannerFailure: injected failure" in result.fault
    failed_tick = round(planner.turns[-1] / scenario.run.dt)
    assert failed_tick == fail_at * planner_ticks(scenario.run.planner_period_s, scenario.run.dt)
    metrics = json.loads((result.folder / "metrics.json").read_text())
    assert metrics["status"] == "planner_error" and metrics["completed"] is False
    trace = read_trace(result.folder)
    assert len(trace["t"]) == failed_tick  # ticks 0 .. failed_tick - 1 flown; none after the failure
    assert metrics["ticks"] == failed_tick
    kinds = [e["event"] for e in events(result.folder)]
    assert kinds[-2:] == ["fault", "stop"]


def test_a_planner_thread_exception_stops_a_realtime_run_long_before_its_duration(tmp_path):
    scenario = scenario_at(STRAIGHT, duration=30.0, mode="realtime")
    planner = Recording(runtime.make_planner(scenario), fail_at=1)
    result = runtime.run_route(scenario, tmp_path, figures=False, planner=planner)
    assert result.status is ExitStatus.PLANNER_ERROR and "injected failure" in result.fault
    metrics = json.loads((result.folder / "metrics.json").read_text())
    assert metrics["status"] == "planner_error"
    trace = read_trace(result.folder)
    assert 0 < len(trace["t"]) == metrics["ticks"]
    assert trace["t"][-1] >= planner.turns[0]  # the failing update saw a tick's state; the run went no further
    assert metrics["sim_time_s"] < scenario.run.duration / 2


def test_the_cli_exits_3_on_a_planner_failure_and_keeps_the_run_folder(quadrotor_fmu, tmp_path, monkeypatch,
                                                                       capsys):
    make = runtime.make_planner
    monkeypatch.setattr(runtime, "make_planner", lambda s, compiled=None: Recording(make(s, compiled), fail_at=2))
    out = tmp_path / "runs"
    code = cli.main(["run", str(L_TURN), "--fmu", str(quadrotor_fmu), "--link", "inproc", "--out", str(out),
                     "--no-recording"])
    assert code == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "planner failed: PlannerFailure" in err[0]
    (folder,) = out.iterdir()
    assert json.loads((folder / "metrics.json").read_text())["status"] == "planner_error"
    assert len(read_trace(folder)["t"]) == 2 * planner_ticks(0.1, load(L_TURN).run.dt)


class Replay:
    """A tune.Stepper that hands back recorded states, one per step, and keeps the commands it is given. The
    trace holds the state each tick flew on, not the one after the last tick: past its end, the last one."""

    def __init__(self, r, r_dot):
        self.r, self.r_dot = r, r_dot
        self.k = 0
        self.commands: list[tuple[float, ...]] = []

    def reset(self, pos0):
        return tuple(self.r[0]), tuple(self.r_dot[0])

    def step(self, t, dt, accel):
        self.commands.append(tuple(float(a) for a in accel))
        self.k = min(self.k + 1, len(self.r) - 1)
        return tuple(self.r[self.k]), tuple(self.r_dot[self.k])


@pytest.fixture(scope="module")
def recorded(di_plant, tmp_path_factory):
    """An L-turn flown in lockstep on the double integrator: its scenario and trace."""
    scenario = load(L_TURN)
    result = runtime.run_route(scenario, tmp_path_factory.mktemp("runs"), plant=di_plant, figures=False)
    assert result.status is ExitStatus.GOAL, result.fault
    trace = read_trace(result.folder)
    axes = ("x", "y", "z")
    r = np.column_stack([trace[f"r_{a}"] for a in axes])
    r_dot = np.column_stack([trace[f"rdot_{a}"] for a in axes])
    u = np.column_stack([trace[f"ua_{a}"] for a in axes])
    return scenario, r, r_dot, u


def drive(vehicle: Vehicle, r, r_dot) -> list[tuple[float, ...]]:
    """The commands a vehicle gives for the recorded states, until it stops."""
    commands = []
    k = 0
    while k < len(r) and (tick := vehicle.step(k, r[k], r_dot[k])) is not None:
        commands.append(tuple(float(a) for a in tick.u_a))
        k += 1
    return commands


def test_lockstep_realtime_and_tuning_give_the_same_commands_for_the_same_states(recorded):
    scenario, r, r_dot, u = recorded
    dt, env, v_max = scenario.run.dt, scenario.environment, scenario.vehicle.v_max
    reference = [tuple(row) for row in u]  # what the lockstep run commanded

    def vehicle(source, planner):
        follower = RouteFollower(planner.route, scenario.controller.law(dt), dt)
        return Vehicle(follower, source, scenario.run.duration, lambda r: None)

    def fixed():
        return FixedRoute(scenario.route, env.cell_size, v_max, scenario.run.hold)

    planner = fixed()
    lockstep = drive(vehicle(ClockedPlanner(planner, planner_ticks(scenario.run.planner_period_s, dt)), planner),
                     r, r_dot)
    planner = fixed()
    # The realtime composition: the thread is the route source. Not started, so that which states its
    # updates see (the wall clock's business) stays out of the comparison: a fixed route gives no new route.
    thread = PlannerThread(planner, scenario.run.planner_period_s)
    realtime = drive(vehicle(thread, planner), r, r_dot)
    task = tune.RouteTask(cells=scenario.route, h=env.cell_size, hold=scenario.run.hold, dt=dt,
                          planner_period_s=scenario.run.planner_period_s)
    stepper = Replay(r, r_dot)
    outcome = tune.fly_route(scenario.controller.law(dt), task, v_max, stepper)
    assert len(reference) > 500
    assert lockstep == reference
    assert stepper.commands == reference
    assert realtime == reference
    assert outcome is tune.FlightOutcome.GOAL and len(stepper.commands) == len(reference)


def test_a_failed_planner_thread_raises_at_the_next_poll_and_the_vehicle_stops_there():
    scenario = load(STRAIGHT)
    dt = scenario.run.dt
    planner = Recording(runtime.make_planner(scenario), fail_at=1)
    clock = iter(float(n) for n in range(1000))
    thread = PlannerThread(planner, 0.1, clock=lambda: next(clock), wait=lambda timeout: False)
    follower = RouteFollower(planner.route, scenario.controller.law(dt), dt)
    vehicle = Vehicle(follower, thread, scenario.run.duration, lambda r: None)
    r, r_dot = follower.z.copy(), np.zeros(3)
    assert vehicle.step(0, r, r_dot) is not None  # the thread's first update sees this state
    thread.start()
    thread.wait_for(0, timeout=60.0)  # returns once the thread has ended: its update raised
    assert isinstance(thread.error, PlannerFailure)
    assert vehicle.step(1, r, r_dot) is None
    assert vehicle.status is ExitStatus.PLANNER_ERROR and vehicle.error is thread.error
    assert vehicle.step(2, r, r_dot) is None  # a stopped vehicle stays stopped


@pytest.mark.parametrize(("dt", "period"), [(0.01, 0.1), (0.005, 0.1), (0.002, 0.1), (0.01, 0.25)])
def test_the_planner_runs_at_its_period_in_simulated_time_whatever_dt(di_plant, tmp_path, dt, period):
    scenario = scenario_at(STRAIGHT, dt=dt, planner_period_s=period, duration=4.0)
    planner = Recording(runtime.make_planner(scenario))
    result = runtime.run_route(scenario, tmp_path, plant=di_plant, figures=False, planner=planner)
    assert result.fault is None
    seconds = math.floor(result.metrics["sim_time_s"])
    assert seconds >= 2
    for second in range(seconds):
        turns = [t for t in planner.turns if second <= t < second + 1 - 1e-9]
        assert len(turns) == round(1 / period) if second else round(1 / period) - 1  # no turn at t = 0
    assert planner.turns == pytest.approx([n * period for n in range(1, len(planner.turns) + 1)], abs=1e-9)


@pytest.mark.parametrize("value", ["0.0", "-0.1", "61.0", "\"fast\""])
def test_planner_period_out_of_range_names_the_key(tmp_path, value):
    text = L_TURN.read_text()
    assert "[run]" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("[run]", f"[run]\nplanner_period_s = {value}", 1))
    with pytest.raises(ScenarioError, match="planner_period_s"):
        load(bad)


def test_the_planner_period_defaults_to_a_tenth_of_a_second():
    assert load(L_TURN).run.planner_period_s == 0.1
