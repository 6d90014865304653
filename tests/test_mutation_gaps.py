"""Tests that close the gaps a round of hand-made mutants found (issue 14): each fails on its mutant.

- a point exactly on the grid's upper face is outside the grid (not `<=`);
- an exact score tie prefers the global request over a boundary cell (the kind in the tie-break key);
- `prefix_consistent` asks for a live state, not just any state a run reaches;
- in lockstep, the planner runs on every tick of its period and on no other, and so do its events;
- each recorded tick's u_a is the law's command for that tick's own z, v, r and r' (r, r' being the STATE
  that answered the previous COMMAND).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from planner_controller.control.vehicle import planner_ticks
from planner_controller.flight import runtime
from planner_controller.flight.metrics import inside_grid, route_metrics
from planner_controller.flight.runlog import MESSAGE_LOG, read_messages, read_trace
from planner_controller.flight.runtime import collides
from planner_controller.planning.environment import Environment, GoalFields
from planner_controller.planning.ltl import prefix_consistent, translate
from planner_controller.planning.receding_horizon import Goals, TargetKind, choose
from planner_controller.scenario import load
from protocol.codec import decode
from protocol.messages import State

REPO = Path(__file__).resolve().parent.parent
RUN_EVENTS = {"start", "stop", "fault", "enter_cell"}  # written by the flight loop, not the planner


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("h", [1.0, 0.3])
def test_a_point_on_the_grids_upper_face_is_outside_the_grid(axis, h):
    env = Environment(shape=(4, 5, 3), cell_size=h)
    upper = np.array(env.shape, dtype=float) * h
    on_face = np.array([0.5 * h] * 3)
    on_face[axis] = upper[axis]
    just_inside = on_face.copy()
    just_inside[axis] = math.nextafter(upper[axis], 0.0)
    assert collides(env, tuple(on_face)) and not collides(env, tuple(just_inside))
    assert inside_grid(np.array([on_face, just_inside]), env).tolist() == [False, True]
    z = np.array([just_inside, just_inside])
    collided = route_metrics(np.array([0.0, 0.005]), z, np.array([just_inside, on_face]), 1.0, env, set())
    assert collided["collided"] is True
    assert route_metrics(np.array([0.0, 0.005]), z, z, 1.0, env, set())["collided"] is False


def test_an_exact_score_tie_prefers_the_global_request_over_a_boundary_cell():
    """The docstring's tie-break (score, kind, cell, Büchi state): GLOBAL_REQUEST before BOUNDARY. The boundary
    cell sorts before the request cell, so a key without the kind would pick the boundary."""
    center, request, boundary, beyond = (5, 5, 5), (8, 5, 5), (2, 5, 5), (0, 5, 5)
    shape = (11, 11, 11)
    grid = np.indices(shape)
    # an open world: the cost-to-go d is the Manhattan distance
    fields = GoalFields(shape, {g: np.abs(grid - np.array(g)[:, None, None, None]).sum(axis=0).astype(np.uint16)
                                for g in (request, beyond)})
    goals = Goals(local=(), successors=(((request, 3), 2.0), ((beyond, 1), 0.0)), hold=False, boundary=(boundary,),
                  sinks=frozenset({request}), cost_to_go=5.0, heading=(request, 3))
    distance = {center: 0, request: 3, boundary: 3}
    # request: 3 + V 2 = 5; boundary: 3 + d((2,5,5), (0,5,5)) 2 + V 0 = 5, a tie
    choice = choose(goals, distance, fields)
    assert choice.kind is TargetKind.GLOBAL_REQUEST and choice.target == request and choice.cost == 5.0
    cheaper = dataclasses.replace(goals, successors=(((request, 3), 2.0), ((beyond, 1), -0.5)))  # boundary better
    assert choose(cheaper, distance, fields).kind is TargetKind.BOUNDARY


def test_prefix_consistent_asks_for_a_live_state():
    aut = translate("GF a & G(a -> X b)")
    visits = [frozenset({"a"})]
    reached = aut.run(visits)
    assert reached and prefix_consistent(aut, visits)
    dead = dataclasses.replace(aut, live=aut.live - reached)  # the same runs, but none can still accept
    assert aut.run(visits) == dead.run(visits) == reached
    assert not prefix_consistent(dead, visits)
    assert prefix_consistent(dataclasses.replace(aut, live=frozenset(reached)), visits)


class RecordingPlanner:
    """The real planner of a scenario, recording the times the flight loop hands it a turn."""

    def __init__(self, planner):
        self.planner = planner
        self.turns: list[float] = []

    def update(self, t, z, r):
        self.turns.append(t)
        return self.planner.update(t, z, r)

    def __getattr__(self, name):
        return getattr(self.planner, name)


@pytest.fixture(scope="module")
def surveillance_run(di_plant, tmp_path_factory):
    """The surveillance mission flown for 30 s in lockstep on the double integrator, its planner recorded."""
    scenario = load(REPO / "scenarios" / "surveillance.toml")
    scenario = dataclasses.replace(scenario, run=dataclasses.replace(scenario.run, duration=30.0))
    recorders: list[RecordingPlanner] = []

    def make_planner(s, compiled=None):
        recorders.append(RecordingPlanner(make_real(s, compiled)))
        return recorders[-1]

    make_real = runtime.make_planner
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runtime, "make_planner", make_planner)
        result = runtime.run_route(scenario, tmp_path_factory.mktemp("runs"), plant=di_plant, figures=False)
    assert result.fault is None, result.fault
    return scenario, result, recorders[0]


def test_in_lockstep_the_planner_runs_on_every_tick_of_its_period_and_no_other(surveillance_run):
    scenario, result, recorder = surveillance_run
    every = planner_ticks(scenario.run.planner_period_s, scenario.run.dt)  # ticks per planner turn
    period = every * scenario.run.dt
    ticks = result.metrics["ticks"]
    expected = [n * every * scenario.run.dt for n in range(1, (ticks - 1) // every + 1)]
    assert len(expected) > 50 and recorder.turns == pytest.approx(expected, abs=1e-12)
    lines = (result.folder / "events.jsonl").read_text().splitlines()
    planner_events = [e for e in map(json.loads, lines) if e["event"] not in RUN_EVENTS]
    assert len({e["t"] for e in planner_events}) > 2  # events at several planner turns, not only at start
    for event in planner_events:
        n = round(event["t"] / period)
        assert event["t"] == pytest.approx(n * period, abs=1e-9), event


def test_each_recorded_u_a_is_the_laws_command_for_that_ticks_own_z_v_r_and_rdot(surveillance_run):
    scenario, result, _ = surveillance_run
    trace = read_trace(result.folder)
    col = {axis: np.column_stack([trace[f"{axis}_{c}"] for c in "xyz"]) for axis in ("z", "v", "r", "rdot", "ua")}
    law = scenario.controller.law()
    assert len(trace["t"]) > 1000
    for z, v, r, rdot, ua in zip(col["z"], col["v"], col["r"], col["rdot"], col["ua"], strict=True):
        assert np.array_equal(law.command(v, z, r, rdot), ua)
    states = [m for m in map(decode, read_messages(result.folder / MESSAGE_LOG)) if isinstance(m, State)]
    assert len(states) == len(trace["t"])  # one STATE answers each tick's COMMAND
    # tick k flies on what the STATE of tick k - 1 said (the start cell at rest for tick 0)
    assert np.array_equal(col["r"][1:], np.array([s.pos for s in states[:-1]]))
    assert np.array_equal(col["rdot"][1:], np.array([s.vel for s in states[:-1]]))
    assert np.array_equal(col["rdot"][0], np.zeros(3))
    moving = np.linalg.norm(col["v"], axis=1) > 0
    assert moving.mean() > 0.5  # the vehicle flew: the commands were not all the trivial zero
