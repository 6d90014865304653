"""The public API: scenarios from dicts and overrides (validated as files are), fly -> Run, the light import."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import planner_controller as pc
from planner_controller import api
from planner_controller.exits import ExitStatus
from planner_controller.flight.runlog import read_trace
from planner_controller.scenario import ScenarioError, load

REPO = Path(__file__).resolve().parent.parent


def l_route(fmu: Path) -> dict:
    """A small fixed-route scenario as a dict: an L through a 4 x 3 x 2 grid, one obstacle beside it."""
    return {
        "name": "dict-l-route",
        "environment": {"shape": [4, 3, 2], "obstacles": [[1, 1, 0]]},
        "route": {"cells": [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]]},
        "vehicle": {"v_max": 0.8},
        "plant": {"fmu": str(fmu)},
        "run": {"duration": 20.0},
    }


def test_a_dict_scenario_flies_and_its_run_matches_its_folder(double_integrator_fmu, di_plant, tmp_path):
    run = pc.fly(l_route(double_integrator_fmu), out=tmp_path, plant=di_plant, recording=False, figures=False)
    assert run.status is ExitStatus.GOAL and run.completed
    on_disk = read_trace(run.folder)
    assert set(run.trace) == set(on_disk)
    for column, values in on_disk.items():
        np.testing.assert_array_equal(run.trace[column], values)
    assert run.metrics == json.loads((run.folder / "metrics.json").read_text())
    assert run.metrics["ticks"] == len(run.trace["t"]) > 100
    lines = (run.folder / "events.jsonl").read_text().splitlines()
    assert [e["event"] for e in run.events] == [json.loads(line)["event"] for line in lines]
    assert run.events[0]["event"] == "start" and run.events[-1] == {"t": run.metrics["sim_time_s"],
                                                                     "event": "stop", "status": "goal"}
    # the run ends in the last route cell, and the folder keeps a scenario that loads again to the same one
    last = np.array([run.trace["r_x"][-1], run.trace["r_y"][-1], run.trace["r_z"][-1]])
    assert tuple(np.floor(last).astype(int)) == (2, 1, 0)
    again = load(run.folder / "scenario.toml")
    assert again.route == run.scenario.route and again.environment.shape == (4, 3, 2)
    opened = pc.Run.open(run.folder)
    assert opened.status is run.status and opened.metrics == run.metrics
    np.testing.assert_array_equal(opened.trace["error"], run.trace["error"])


def test_a_dict_is_refused_exactly_as_the_same_file_is(double_integrator_fmu, tmp_path):
    bad = l_route(double_integrator_fmu)
    bad["route"]["cells"][2] = [1, 1, 0]  # the obstacle
    file = tmp_path / "bad.toml"
    file.write_text(api.toml_text(bad))
    with pytest.raises(ScenarioError) as from_file:
        load(file)
    with pytest.raises(ScenarioError) as from_dict:
        pc.load_scenario(bad)
    assert (from_dict.value.field_path, from_dict.value.expected, from_dict.value.found) == \
           (from_file.value.field_path, from_file.value.expected, from_file.value.found) == \
           ("route.cells[2]", "a free cell", "[1, 1, 0], an obstacle of environment.obstacles")
    assert str(from_dict.value).startswith("<dict>: route.cells[2]:")


def test_overrides_are_dotted_keys_applied_before_validation(double_integrator_fmu, tmp_path):
    path = REPO / "scenarios" / "surveillance.toml"
    base = load(path)
    changed = pc.load_scenario(path, overrides={"vehicle.v_max": 0.9, "run.duration": 12.5,
                                                "planner.patience": 7})
    assert (changed.vehicle.v_max, changed.run.duration, changed.mission.patience) == (0.9, 12.5, 7)
    assert changed.environment.obstacle_cells() == base.environment.obstacle_cells()
    assert changed.environment.global_requests == base.environment.global_requests
    assert changed.mission.formula == base.mission.formula
    assert tomllib.loads(changed.text)["vehicle"]["v_max"] == 0.9  # the run folder keeps what was flown
    with pytest.raises(ScenarioError, match=r"vehicle\.v_max: expected a speed"):
        pc.load_scenario(path, overrides={"vehicle.v_max": -1.0})
    with pytest.raises(ScenarioError, match=r"vehicle\.v_max: expected a table to hold vehicle\.v_max\.x"):
        pc.load_scenario(path, overrides={"vehicle.v_max.x": 1.0})
    with pytest.raises(ScenarioError, match="a dotted key"):
        pc.load_scenario(path, overrides={"vehicle..v_max": 1.0})
    with pytest.raises(ScenarioError, match="vehicle.speed: expected one of the keys"):
        pc.load_scenario(l_route(double_integrator_fmu), overrides={"vehicle.speed": 1.0})


def test_values_toml_cannot_hold_are_one_line_errors(double_integrator_fmu):
    scenario = l_route(double_integrator_fmu)
    scenario["vehicle"]["v_max"] = None
    with pytest.raises(ScenarioError, match=r"^<dict>: vehicle\.v_max: expected a TOML value .* found NoneType$"):
        pc.load_scenario(scenario)
    scenario["vehicle"] = {3: 1.0}
    with pytest.raises(ScenarioError, match="string keys"):
        pc.load_scenario(scenario)
    scenario["vehicle"] = {"v_max": float("nan")}
    with pytest.raises(ScenarioError, match=r"vehicle\.v_max: expected a speed .* found number nan"):
        pc.load_scenario(scenario)


SCALARS = (st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=False)
           | st.text(st.characters(blacklist_categories=("Cs",))))
KEYS = st.text(min_size=0, max_size=8)
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(KEYS, inner, max_size=4),
                      max_leaves=12)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.dictionaries(KEYS, VALUES | st.dictionaries(KEYS, VALUES, max_size=4), max_size=5))
def test_toml_text_reads_back_as_the_same_data(data):
    """The oracle is Python's own TOML reader: what toml_text writes, tomllib reads back unchanged."""
    assert tomllib.loads(api.toml_text(data)) == data


def test_fly_refuses_an_unknown_link(double_integrator_fmu, tmp_path):
    with pytest.raises(ValueError, match="link: expected one of udp, inproc, found 'carrier-pigeon'"):
        pc.fly(l_route(double_integrator_fmu), link="carrier-pigeon", out=tmp_path)
    assert not any(tmp_path.iterdir())  # refused before any run folder


def test_importing_the_package_loads_no_heavy_module():
    code = ("import sys, planner_controller as pc; pc.load_scenario; "
            "print(sorted(m for m in ('numpy', 'matplotlib', 'spot', 'rerun', 'scipy') if m in sys.modules))")
    bare = subprocess.run([sys.executable, "-c", "import sys, planner_controller; print(sorted(m for m in "
                           "('numpy', 'matplotlib', 'spot', 'rerun', 'scipy') if m in sys.modules))"],
                          capture_output=True, text=True, check=True)
    assert bare.stdout.strip() == "[]"
    used = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "matplotlib" not in used.stdout and "rerun" not in used.stdout


def shown(capsys, argv: list[str]) -> str:
    """What the command line prints for argv (--help, --version), in this process."""
    from planner_controller import cli

    with pytest.raises(SystemExit) as exited:
        cli.main(argv)
    assert exited.value.code == 0
    return capsys.readouterr().out


def test_version_comes_from_the_package_metadata(capsys):
    from importlib import metadata

    assert pc.__version__ == metadata.version("quadrotor-hybrid")
    assert shown(capsys, ["--version"]).strip() == f"python -m planner_controller {pc.__version__}"


def test_help_names_no_source_file_and_explains_every_argument(capsys):
    for command in ([], ["run"], ["replay"], ["tune"], ["experiments"]):
        assert ".py" not in shown(capsys, [*command, "--help"])
    run_help = shown(capsys, ["run", "--help"])
    assert "the scenario file" in run_help and "--figure-format {png,svg,pdf}" in run_help


def test_the_package_is_typed():
    assert (REPO / "planner_controller" / "py.typed").is_file()
    assert "py.typed" in tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "package-data"]["planner_controller"]


def test_to_pandas_is_the_trace_or_a_clear_import_error(double_integrator_fmu, di_plant, tmp_path):
    run = pc.fly(l_route(double_integrator_fmu), out=tmp_path, plant=di_plant, recording=False, figures=False)
    try:
        import pandas  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="needs pandas: pip install pandas"):
            run.to_pandas()
        return
    frame = run.to_pandas()
    assert list(frame.columns) == list(run.trace) and len(frame) == run.metrics["ticks"]
    assert math.isclose(frame["error"].max(), run.metrics["max_tracking_error_m"])


def test_a_run_replays_bit_for_bit_on_its_own_fmu(double_integrator_fmu, di_plant, tmp_path):
    run = pc.fly(l_route(double_integrator_fmu), out=tmp_path, plant=di_plant, recording=False, figures=False)
    again = run.replay()
    assert again.comparison["identical"] is True
    assert again.comparison["commands"] == run.metrics["ticks"]
    assert again.folder.parent == run.folder and (again.folder / "comparison.json").is_file()


def test_tune_gains_tunes_on_the_fmu_from_a_dict_scenario(double_integrator_fmu):
    result = pc.tune_gains("pd", "ramp", l_route(double_integrator_fmu), seed=2, max_evals=10)
    assert set(result.gains) == {"kp_xy", "kd_xy", "kp_z", "kd_z"}
    assert result.best.cost <= result.start.cost  # the start point is in DE's population
    assert result.problem.fmu == double_integrator_fmu.resolve()
    with pytest.raises(ValueError, match="--controller"):
        pc.tune_gains("lqr")


def test_a_dict_too_deep_or_too_large_is_refused_in_one_line(double_integrator_fmu):
    deep: list = []
    for _ in range(100_000):
        deep = [deep]
    scenario = l_route(double_integrator_fmu)
    scenario["description"] = deep
    with pytest.raises(ScenarioError, match=r"^<dict>: \(syntax\): expected tables and arrays nested"):
        pc.load_scenario(scenario)
    scenario["description"] = "x" * (2 << 20)
    with pytest.raises(ScenarioError, match=r"^<dict>: \(file\): expected a scenario of at most 1048576 bytes"):
        pc.load_scenario(scenario)
