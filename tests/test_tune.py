"""Gain tuning: the ramp and route objectives, the ASR constraint, the optimizer's reproducibility, and the
`tune` command's gains file, report and one-line errors."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_controller import cli
from planner_controller.control import laws
from planner_controller.control.interface import (
    AccelerationLaw,
    AsrInterface,
    PdController,
    check_input_bound,
    input_bound,
)
from planner_controller.control.laws import PD_TABLE_1
from planner_controller.scenario import load
from planner_controller.studies import tune, tune_report

REPO = Path(__file__).resolve().parent.parent
COMPARISON = REPO / "scenarios" / "routes" / "comparison.toml"
SHORT_RAMP = tune.Ramp(duration=2.0)  # s: the transient and a second of the tight envelope
QUICK = {"max_evals": 24, "workers": 2}  # 2 generations of 12 on the 4 PD gains


@pytest.fixture(autouse=True, scope="module")
def _close_plants():
    yield
    tune.close_plants()


def turn_scenario(tmp_path: Path, fmu: Path, u_max: float = 4.0) -> Path:
    """Four cells along x, then a turn to y, inside a 6 x 4 x 3 grid: every side of the route is a free cell
    outside it, and the turn is where a fast flight overshoots."""
    path = tmp_path / "turn.toml"
    path.write_text(f"""
name = "turn"
[environment]
shape = [6, 4, 3]
[route]
cells = [[1, 1, 1], [2, 1, 1], [3, 1, 1], [4, 1, 1], [4, 2, 1]]
[controller]
kind = "asr"
u_max = {u_max}
[plant]
fmu = "{fmu}"
[run]
hold = 0.5
""")
    return path


# ---- the ramp cost -----------------------------------------------------------------------------------------


def test_the_envelope_is_loose_before_the_settling_time_and_tight_after():
    env = tune.Envelope(settle_time=3.0, start_width=0.15, final_width=0.05)
    assert env.width(np.array([0.0, 2.995, 3.0, 7.0])).tolist() == [0.15, 0.15, 0.05, 0.05]


@pytest.mark.parametrize(("error", "penalized"), [
    pytest.param(0.04, False, id="inside the tight bound"),
    pytest.param(-0.04, False, id="inside, negative"),
    pytest.param(0.06, True, id="outside the tight bound"),
    pytest.param(-0.06, True, id="outside, negative"),
])
def test_the_penalty_counts_only_the_error_beyond_the_envelope(error, penalized):
    ramp = tune.Ramp(duration=4.0, envelope=tune.Envelope(settle_time=1.0, start_width=0.1, final_width=0.05))
    errors = np.zeros((ramp.ticks, 3))
    errors[:, 1] = error
    cost = tune.ramp_cost(ramp, errors)
    assert cost.ise == pytest.approx(ramp.duration * error**2)
    late = ramp.times() >= 1.0
    expected = ramp.penalty_weight * ramp.dt * late.sum() * max(abs(error) - 0.05, 0.0) ** 2
    assert (cost.penalty > 0.0) is penalized
    assert cost.penalty == pytest.approx(expected)
    assert cost.total == pytest.approx(cost.ise + cost.penalty)


def test_a_stopped_run_scores_its_missing_ticks_at_the_divergence_limit():
    ramp = tune.Ramp(duration=1.0)
    flown = np.full((50, 3), 0.01)
    padded = np.vstack([flown, np.full((ramp.ticks - 50, 3), ramp.divergence)])
    stopped, continued = tune.ramp_cost(ramp, flown), tune.ramp_cost(ramp, padded)
    assert stopped.diverged and not continued.diverged
    assert stopped.total == pytest.approx(continued.total)
    assert stopped.total > tune.ramp_cost(ramp, np.full((ramp.ticks, 3), 0.5)).total


class Push(AccelerationLaw):
    """A law that accelerates along +x whatever the error: the vehicle runs away from the ramp."""

    name = "push"
    u_max = 4.0

    def raw_command(self, v, z, r, r_dot):
        return np.array([4.0, 0.0, 0.0])


def test_fly_ramp_stops_where_the_error_passes_the_divergence_limit(quadrotor_fmu):
    problem = tune.problem_for("pd", "ramp", fmu=quadrotor_fmu)
    run = tune.fly_ramp(Push(), problem.ramp, problem.stepper())
    assert 0 < len(run.t) < problem.ramp.ticks
    assert np.max(np.abs(run.error)) <= problem.ramp.divergence
    assert run.error[-1, 0] > 0.5  # it ran ahead along x, not behind
    assert tune.ramp_cost(problem.ramp, run.error).diverged


def test_table_1_on_the_ramp_starts_at_zero_error_and_stays_inside_the_envelope(quadrotor_fmu):
    problem = tune.problem_for("pd", "ramp", fmu=quadrotor_fmu)
    run = tune.fly_ramp(PdController(**PD_TABLE_1), problem.ramp, problem.stepper())
    assert len(run.t) == problem.ramp.ticks
    assert np.all(run.error[0] == 0.0)
    assert np.all(run.error[1:40] < 0.0)  # the vehicle lags the reference while it accelerates
    cost = tune.ramp_cost(problem.ramp, run.error)
    assert cost.penalty == 0.0  # the envelope's defaults are sized so that Table 1 just fits
    assert 0.12 < np.max(np.abs(run.error)) < problem.ramp.envelope.start_width


# ---- the route objective's pieces --------------------------------------------------------------------------

ROW = frozenset({(1, 1, 1), (2, 1, 1), (3, 1, 1)})


@pytest.mark.parametrize(("point", "clear"), [
    pytest.param((2.5, 1.5, 1.5), True, id="centre"),
    pytest.param((2.97, 1.5, 1.5), True, id="near a face shared with the next route cell"),
    pytest.param((2.5, 1.97, 1.5), False, id="within the margin of a side cell"),
    pytest.param((2.5, 1.93, 1.5), True, id="just outside the margin of a side cell"),
    pytest.param((3.97, 1.5, 1.5), False, id="within the margin of the cell past the end"),
    pytest.param((2.97, 1.97, 1.5), False, id="near an edge"),
])
def test_clear_of_unassigned_keeps_the_margin_from_cells_off_the_route(point, clear):
    assert tune.clear_of_unassigned(point, ROW, 1.0, 0.05) is clear


@pytest.mark.parametrize("critical", [0.05, 0.2, 0.33, 0.9, 1.41, 2.49, 2.5, 3.0])
def test_bisection_returns_a_speed_that_passed_within_the_tolerance_of_the_critical_one(critical):
    found = tune.max_safe_speed(lambda v: v <= critical, 0.2, 2.5, 0.025)
    if critical < 0.2:
        assert found.v_safe == 0.0
    else:
        assert found.v_safe <= critical < found.v_safe + 0.025 or found.v_safe == 2.5
        assert (found.v_safe, True) in found.flights
    assert all(ok == (v <= critical) for v, ok in found.flights)
    assert len(found.flights) <= 2 + math.ceil(math.log2(2.3 / 0.025))


def test_bisection_over_an_empty_range_flies_nothing():
    assert tune.max_safe_speed(lambda v: True, 1.0, 0.5, 0.025) == tune.Bisection(0.0, ())


@pytest.mark.parametrize(("k", "v_max", "u_max", "outcome"), [
    pytest.param(1.0, 1.2, 4.0, tune.FlightOutcome.GOAL, id="k=1 at 1.2 m/s"),
    pytest.param(1.0, 2.0, 4.0, tune.FlightOutcome.LEFT_CELLS, id="k=1 at 2 m/s: too slow a loop"),
    pytest.param(2.0, 2.5, 4.0, tune.FlightOutcome.GOAL, id="k=2 at 2.5 m/s"),
    pytest.param(2.0, 2.5, 1.0, tune.FlightOutcome.LEFT_CELLS, id="k=2 at 2.5 m/s, u_max=1: too weak"),
])
def test_fly_route_overshoots_the_turn_when_the_loop_is_too_slow_or_too_weak(tmp_path, quadrotor_fmu, k,
                                                                             v_max, u_max, outcome):
    problem = tune.problem_for("asr", "route", load(turn_scenario(tmp_path, quadrotor_fmu)))
    law = AsrInterface(alpha=1.0, k=k, u_max=u_max)
    assert tune.fly_route(law, problem.route, v_max, problem.stepper()) is outcome


# ---- the ASR constraint ------------------------------------------------------------------------------------

ASR_POINTS = st.tuples(st.floats(*laws.ASR_LOG_ALPHA), st.floats(*laws.ASR_K_FRACTION))


@settings(max_examples=200, derandomize=True, deadline=None)
@given(x=ASR_POINTS, u_max=st.floats(0.5, 20.0), v_max=st.floats(0.1, 3.0))
def test_every_point_of_the_asr_ramp_box_satisfies_the_input_bound(x, u_max, v_max):
    problem = tune.Problem(controller="asr", objective="ramp", fmu=Path("unused.fmu"), u_max=u_max,
                           start_gains=(("alpha", 1.0), ("k", 1.0)), bound_speed=v_max)
    law = problem.law(x)
    assert check_input_bound(law.alpha, law.k, v_max, u_max).tight_holds
    if x[1] == 1.0:  # the top of the box is the bound itself
        assert input_bound(law.alpha, law.k, v_max) == pytest.approx(u_max, rel=1e-9)


@settings(max_examples=200, derandomize=True, deadline=None)
@given(alpha=st.floats(0.05, 20.0), k=st.floats(*laws.ASR_K), u_max=st.floats(0.5, 20.0))
def test_the_speed_limit_of_the_route_objective_is_the_input_bound_inverted(alpha, k, u_max):
    v = laws.asr_speed_limit(alpha, k, u_max)
    assert input_bound(alpha, k, v) <= u_max
    assert input_bound(alpha, k, v * 1.001) > u_max


@pytest.mark.parametrize("objective", ["ramp", "route"])
def test_no_asr_point_evaluated_or_returned_violates_the_input_bound(tmp_path, quadrotor_fmu, objective):
    scenario = load(turn_scenario(tmp_path, quadrotor_fmu, u_max=2.0))  # a bound that binds
    search = tune.SpeedSearch(v_lo=0.4, v_hi=2.5, tolerance=0.3)
    problem = tune.problem_for("asr", objective, scenario, ramp=SHORT_RAMP, search=search)
    result = tune.tune(problem, tune.TuneOptions(seed=3, max_evals=10, workers=2))
    assert result.bound is not None and result.bound.tight_holds
    if objective == "ramp":
        for scored in result.evaluations:
            gains = problem.gains(scored.x)
            assert check_input_bound(gains["alpha"], gains["k"], problem.bound_speed, 2.0).tight_holds
    else:
        gains = result.gains
        limit = laws.asr_speed_limit(gains["alpha"], gains["k"], 2.0)
        assert limit < search.v_hi  # the bound, not the search range, caps the speeds flown
        assert all(v <= limit for v, _ in result.best.flights)
        assert 0.0 < result.best.v_max <= limit


# ---- the optimizer -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("parameters", [2, 4])
@pytest.mark.parametrize("budget", [10, 24, 100, 4000])
def test_the_budget_plan_leaves_at_least_one_generation_and_stays_within_the_budget(parameters, budget):
    how = tune.plan(parameters, budget, 8)
    assert how.maxiter >= 1 and how.members * (how.maxiter + 1) <= budget
    assert tune.MIN_MEMBERS <= how.members <= 8 * parameters


def test_a_small_tuning_run_lowers_the_cost_from_its_start_point(quadrotor_fmu):
    problem = tune.problem_for("pd", "ramp", fmu=quadrotor_fmu, ramp=SHORT_RAMP)
    result = tune.tune(problem, tune.TuneOptions(seed=1, **QUICK))
    assert result.start_x == tuple(PD_TABLE_1[k] for k in problem.names)
    assert result.best.cost < 0.5 * result.start.cost
    assert result.best.cost == min(s.cost for s in result.evaluations)
    assert result.nfev == len(result.evaluations) <= QUICK["max_evals"]
    lo, hi = np.array(problem.bounds).T
    assert np.all(lo <= result.x) and np.all(np.array(result.x) <= hi)


def test_the_same_seed_gives_the_same_result_whatever_the_number_of_workers(quadrotor_fmu):
    problem = tune.problem_for("pd", "ramp", fmu=quadrotor_fmu, ramp=SHORT_RAMP)

    def trace(seed: int, workers: int):
        result = tune.tune(problem, tune.TuneOptions(seed=seed, max_evals=24, workers=workers))
        return result.x, result.best.cost, [(s.x, s.cost) for s in result.evaluations]

    first = trace(7, 2)
    assert trace(7, 2) == first
    assert trace(7, 1) == first
    assert trace(8, 2)[2] != first[2]


@pytest.mark.parametrize(("field", "value", "message"), [
    ("seed", -1, "--seed: expected an integer >= 0, found -1"),
    ("workers", 0, "--workers: expected an integer in [1, 256], found 0"),
    ("workers", 100_000, "--workers: expected an integer in [1, 256], found 100000"),
    ("max_evals", 9, "--max-evals: expected an integer >= 10, found 9"),
    ("tol", 0.0, "tol: expected a number > 0, found 0.0"),
])
def test_bad_options_are_one_line_errors(field, value, message):
    with pytest.raises(tune.TuneError) as caught:
        tune.TuneOptions(**{field: value})
    assert str(caught.value) == message


# ---- the command -------------------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["pd", "asr"])
def test_tune_writes_a_gains_file_that_a_scenario_loads(tmp_path, quadrotor_fmu, capsys, controller):
    code = cli.main(["tune", "--controller", controller, "--fmu", str(quadrotor_fmu), "--out", str(tmp_path),
                     "--max-evals", "10", "--workers", "2"])
    out, err = capsys.readouterr()
    assert code == cli.EXIT_OK, err
    (folder,) = tmp_path.glob(f"tune-{controller}-ramp-*")
    assert f"tune folder: {folder}" in out
    for name in ("gains.toml", "report.md", "result.json", "convergence.png", "ramp_response.png",
                 "error_envelope.png"):
        assert (folder / name).is_file(), name
    result = json.loads((folder / "result.json").read_text())
    assert result["cost"] < result["start_cost"]
    counts = [(int(n), int(total)) for n, total in re.findall(r"\| *(\d+)/(\d+) \[", err)]
    assert {total for _, total in counts} == {result["budget"]}  # the plan's evaluations, from the start
    assert counts[-1][0] == result["nfev"] and "eval/s" in err
    scenario_file = tmp_path / "uses_gains.toml"
    include = f'gains = "{folder / "gains.toml"}"'
    scenario_file.write_text(COMPARISON.read_text().replace('kind = "asr"', include))
    spec = load(scenario_file).controller
    assert spec.kind == controller and spec.gains_file == (folder / "gains.toml").resolve()
    gains = result["gains"]
    expected = laws.law_class(controller)(**gains)
    assert spec.law() == expected
    report = (folder / "report.md").read_text()
    assert ("## Table 1 check" in report) is (controller == "pd")
    assert "wall time" in report


def test_table_1_check_reports_both_gain_sets(tmp_path, quadrotor_fmu):
    problem = tune.problem_for("pd", "ramp", fmu=quadrotor_fmu)
    result = tune.tune(problem, tune.TuneOptions(seed=1, max_evals=10))
    tuned = tune_report.ramp_run(problem, result.x)
    text = "\n".join(tune_report.table_1_section(result, tuned))
    assert "| Table 1 (thesis) | 1.061 | 0.911 | 0.966 | 1.061 |" in text
    assert "Table 1 is inside our envelope" in text


@pytest.mark.parametrize(("args", "expected"), [
    pytest.param(["--controller", "pd", "--objective", "speed"], "--objective: expected one of ramp, route, "
                 "found 'speed'", id="bad objective"),
    pytest.param(["--controller", "lqr"], "--controller: expected one of asr, pd, found 'lqr'",
                 id="bad controller"),
    pytest.param(["--controller", "pd", "--objective", "route"], "--objective route: expected --scenario",
                 id="route without a scenario"),
    pytest.param(["--controller", "asr", "--objective", "route", "--scenario", "{no_route}",
                  "--fmu", "{fmu}"],
                 "{no_route}: route: expected a [route] section for the route objective",
                 id="scenario without a route"),
    pytest.param(["--controller", "pd", "--fmu", "missing.fmu"], "--fmu: expected an existing FMU file",
                 id="missing fmu"),
    pytest.param(["--controller", "pd", "--workers", "0"], "--workers: expected an integer in [1, 256]",
                 id="no workers"),
])
def test_bad_input_is_one_line_and_exit_code_2(tmp_path, capsys, quadrotor_fmu, args, expected):
    no_route = tmp_path / "no_route.toml"  # a valid scenario (a mission), so tune's own check refuses it
    no_route.write_text('name = "no_route"\n[environment]\nshape = [4, 4, 4]\n'
                        '[requests]\nglobal = { a = [[2, 2, 1]] }\n[mission]\nformula = "F a"\n'
                        '[vehicle]\nstart = [1, 1, 1]\n')
    assert load(no_route).mission is not None
    code = cli.main(["tune", "--out", str(tmp_path),
                     *(a.format(no_route=no_route, fmu=quadrotor_fmu) for a in args)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_BAD_INPUT
    assert len(err.strip().splitlines()) == 1, err
    assert expected.format(no_route=no_route) in err
    assert not list(tmp_path.glob("tune-*"))


def test_a_scenario_without_a_route_is_refused_by_the_route_objective(quadrotor_fmu):
    scenario = dataclasses.replace(load(COMPARISON), route=None)
    with pytest.raises(tune.TuneError, match=r"comparison\.toml: route: expected a \[route\] section"):
        tune.problem_for("pd", "route", scenario, fmu=quadrotor_fmu)
