"""Swapping in any plant (issue 11): foreign names, an FMU that cannot be placed, FMI 3.0 and Model Exchange,
replay onto another FMU, the checks of a bad map, and `inspect`.

The foreign FMU is `lagged_point` (plant_fmu/fmus/lagged_point/, built from C here): a point mass behind a
first-order acceleration lag (tau = 0.05 s) whose inputs are acc_x/y/z, outputs pos_* and vel_*, and start
parameters start_x ... start_vz. `lagged_point_unplaced` is the same model without any start parameter: it
always starts at its own (-1, 2, 0.5) m.
"""

from __future__ import annotations

import dataclasses
import json
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner_controller import cli
from planner_controller.exits import ExitStatus
from planner_controller.flight import replay, runtime
from planner_controller.flight.runlog import MESSAGE_LOG, read_messages, read_trace
from planner_controller.grid import cell_center
from planner_controller.scenario import ScenarioError, load
from plant_fmu import build
from plant_fmu.contract import CONTRACT_NAMES, MapError, Missing, check_map
from plant_fmu.inspection import propose
from plant_fmu.plant import FMI2_CS, FMI2_ME, FMI3_CS, FmuCallError, InitialState, Plant
from protocol import State, decode

REPO = Path(__file__).resolve().parent.parent
L_TURN = REPO / "scenarios" / "routes" / "02_l_turn.toml"
SPIRAL = REPO / "scenarios" / "routes" / "05_rising_spiral.toml"
SURVEILLANCE = REPO / "scenarios" / "surveillance.toml"
WAIT_S = 60.0  # s, generous bound on a subprocess that must end
MOTION_MAP = {"ax_cmd": "acc_x", "ay_cmd": "acc_y", "az_cmd": "acc_z", "x": "pos_x", "y": "pos_y", "z": "pos_z",
              "vx": "vel_x", "vy": "vel_y", "vz": "vel_z"}
START_MAP = {"x0": "start_x", "y0": "start_y", "z0": "start_z", "vx0": "start_vx", "vy0": "start_vy",
             "vz0": "start_vz"}
FOREIGN_MAP = {**MOTION_MAP, **START_MAP}
LAGGED_POINT_START = (-1.0, 2.0, 0.5)  # m, model.c's start values of start_x, start_y, start_z


@pytest.fixture(scope="session")
def swap_fmus() -> dict[str, Path]:
    """The FMI 3.0 and Model Exchange double integrators and the two foreign FMUs, built from C."""
    return {name: build.build(name) for name in build.VARIANTS}


def toml_map(names: dict[str, str]) -> str:
    return "".join(f'{key} = "{value}"\n' for key, value in names.items())


def scenario_with(tmp_path: Path, source: Path, fmu: Path, block: str) -> Path:
    """`source` with a [plant] section for `fmu` and the [plant.variables] lines `block`."""
    path = tmp_path / f"{source.stem}-{fmu.stem}.toml"
    path.write_text(f'{source.read_text()}\n[plant]\nfmu = "{fmu}"\n\n[plant.variables]\n{block}')
    return path


def positions(folder: Path) -> np.ndarray:
    trace = read_trace(folder)
    return np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])


def start_of(scenario) -> np.ndarray:
    return np.array(cell_center(scenario.vehicle.start, scenario.environment.cell_size))


def first_state(folder: Path) -> State:
    return next(m for m in map(decode, read_messages(folder / MESSAGE_LOG)) if isinstance(m, State))


# ---- foreign names for everything ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def l_turn_runs(swap_fmus, tmp_path_factory) -> dict[str, tuple]:
    """The L turn flown once on each foreign FMU: name -> (scenario, RunResult)."""
    runs = {}
    for name, names in (("lagged_point", FOREIGN_MAP), ("lagged_point_unplaced", MOTION_MAP)):
        folder = tmp_path_factory.mktemp(name)
        scenario = load(scenario_with(folder, L_TURN, swap_fmus[name], toml_map(names)))
        runs[name] = (scenario, runtime.run_route(scenario, folder, figures=False))
    return runs


def test_a_foreign_fmu_flies_a_route_from_the_scenarios_start(l_turn_runs):
    scenario, result = l_turn_runs["lagged_point"]
    assert scenario.plant.variables["x0"] == "start_x"
    m = result.metrics
    assert result.status is ExitStatus.GOAL, result.fault
    assert m["fmu"]["model_name"] == "lagged_point"
    assert m["frame_offset_m"] == [0.0, 0.0, 0.0]
    assert not m["collided"] and not m["left_assigned_cells"]
    # the FMU itself was placed at the start (its own start is (-1, 2, 0.5)): the first STATE is there
    assert np.allclose(first_state(result.folder).pos, start_of(scenario), atol=1e-3)
    assert np.allclose(positions(result.folder)[1], start_of(scenario), atol=1e-3)


def test_a_foreign_fmu_flies_the_surveillance_mission(swap_fmus, tmp_path):
    scenario = load(scenario_with(tmp_path, SURVEILLANCE, swap_fmus["lagged_point"], toml_map(FOREIGN_MAP)))
    result = runtime.run_route(scenario, tmp_path, figures=False)
    m = result.metrics
    assert result.status is ExitStatus.GOAL, result.fault
    assert m["mission_consistent"] is True and m["plan_verified"] is True
    assert m["cycles"] >= 2
    assert [v for v in m["visits"] if v][:4] == [["photo"], ["upload"], ["photo"], ["upload"]]
    assert sorted(s["name"] for s in m["local_requests_served"]) == ["assist", "extinguish"]
    assert not m["collided"]
    assert np.allclose(positions(result.folder)[1], start_of(scenario), atol=1e-3)


# ---- an FMU that cannot be placed ---------------------------------------------------------------------------


def test_an_fmu_without_initial_state_parameters_flies_in_a_shifted_frame(swap_fmus, l_turn_runs):
    with Plant(swap_fmus["lagged_point_unplaced"], MOTION_MAP) as plant:  # where it starts, asked of the FMU
        own_start = np.array(plant.reset().pos)
        assert not set(START_MAP) & set(plant.binding.variables)
    assert np.array_equal(own_start, LAGGED_POINT_START)
    scenario, result = l_turn_runs["lagged_point_unplaced"]
    m = result.metrics
    assert result.status is ExitStatus.GOAL, result.fault
    offset = start_of(scenario) - own_start
    assert m["frame_offset_m"] == pytest.approx(list(offset), abs=1e-12)
    assert "frame" in cli.summary(result, m) and f"{offset[0]:.3f}" in cli.summary(result, m)
    # the wire carries the FMU's own frame; the trace is in world coordinates, from the start to the goal cell
    assert np.allclose(first_state(result.folder).pos, own_start, atol=1e-3)
    r = positions(result.folder)
    assert np.allclose(r[1], start_of(scenario), atol=1e-3)
    goal = np.array(cell_center(scenario.route[-1], scenario.environment.cell_size))
    assert np.all(np.abs(r[-1] - goal) < 0.5 * scenario.environment.cell_size)
    assert not m["left_assigned_cells"] and not m["collided"]
    # and it is the placed run, moved: the two world traces agree to rounding
    placed = positions(l_turn_runs["lagged_point"][1].folder)
    assert placed.shape == r.shape
    assert np.max(np.abs(placed - r)) < 1e-9


# ---- FMI 3.0 co-simulation and FMI 2.0 Model Exchange ---------------------------------------------------------

UNIT_ROUNDOFF = 2.0**-53


def rounding_tolerance(law, dt: float, ticks: int, extent: float) -> float:
    """Largest per-axis position difference (m) rounding alone can make between two integrations of r'' = u
    that agree in exact arithmetic, flown closed loop for `ticks` ticks.

    The Model Exchange run integrates each tick with RK4, which is exact for a held u on r'' = u; the
    co-simulation run uses the closed form. Each tick the two results differ by rounding only: at most
    delta = 8 u R (u the unit roundoff, R the largest coordinate, about eight rounded operations each). The
    controller feeds a difference back through u = -kp e - kd r_dot (the norm clamp only shrinks it), so the
    per-axis error (dr, dv) evolves by M = [[1 - kp dt^2/2, dt - kd dt^2/2], [-kp dt, 1 - kd dt]] plus each
    tick's rounding, and is bounded by delta * sum_j ||M^j||_inf over the ticks flown.
    """
    asr = law.name == "asr"
    gains = [(law.position_gain, law.k)] if asr else [(law.kp_xy, law.kd_xy), (law.kp_z, law.kd_z)]
    worst = 0.0
    for kp, kd in gains:
        m = np.array([[1 - kp * dt**2 / 2, dt - kd * dt**2 / 2], [-kp * dt, 1 - kd * dt]])
        power, total = np.eye(2), 0.0
        for _ in range(ticks):
            total += np.abs(power).sum(axis=1).max()
            power = m @ power
        worst = max(worst, total)
    return worst * 8 * UNIT_ROUNDOFF * extent


def test_the_variants_are_the_kinds_they_say(swap_fmus):
    kinds = {"double_integrator_fmi3": FMI3_CS, "double_integrator_me": FMI2_ME, "lagged_point": FMI2_CS}
    for name, kind in kinds.items():
        with Plant(swap_fmus[name], FOREIGN_MAP if name == "lagged_point" else None) as plant:
            assert plant.kind == kind


@pytest.mark.parametrize("name", ["double_integrator_fmi3", "double_integrator_me"])
def test_each_kind_resets_rewinds_and_refuses_a_wrong_communication_point(double_integrator_fmu, swap_fmus, name):
    """Open loop, seeded random commands: the same states as FMI 2.0 co-simulation (FMI 3.0 bit for bit, Model
    Exchange to rounding), a reset that starts over exactly, a snapshot that rewinds bit for bit."""
    rng = np.random.default_rng(11)
    commands = [tuple(a) for a in rng.uniform(-3.0, 3.0, size=(400, 3))]
    initial = InitialState(pos=(3.5, 1.5, 2.5), vel=(0.2, -0.1, 0.3))
    with Plant(double_integrator_fmu) as cs, Plant(swap_fmus[name]) as other:
        flown = []
        for plant in (cs, other):
            plant.reset(initial=initial)
            flown.append([plant.step(n * 0.005, 0.005, a) for n, a in enumerate(commands)])
        for a, b in zip(*flown, strict=True):
            if name.endswith("fmi3"):
                assert a == b
            else:
                assert np.max(np.abs(np.subtract(a.pos, b.pos))) < 1e-12
                assert np.max(np.abs(np.subtract(a.vel, b.vel))) < 1e-12
        assert other.reset(initial=initial).pos == initial.pos
        snapshot = other.save()
        first = [other.step(n * 0.005, 0.005, a) for n, a in enumerate(commands[:50])]
        other.restore(snapshot)
        again = [other.step(n * 0.005, 0.005, a) for n, a in enumerate(commands[:50])]
        other.free_snapshot(snapshot)
        assert first == again
        with pytest.raises(FmuCallError, match="communication point"):
            other.step(3.0, 0.005, (0.0, 0.0, 0.0))


@pytest.mark.parametrize("kind", ["asr", "pd"])
def test_fmi3_and_model_exchange_fly_the_route_as_the_fmi2_cosimulation_does(double_integrator_fmu, swap_fmus,
                                                                            tmp_path, kind):
    """FMI 3.0: the same model.c behind another layer, so the same trace byte for byte (tolerance 0). Model
    Exchange: within rounding_tolerance of the co-simulation run (measured: about 2e-13 m on this route)."""
    base = load(SPIRAL)
    folders = {}
    for name, fmu in (("cs", double_integrator_fmu), ("fmi3", swap_fmus["double_integrator_fmi3"]),
                      ("me", swap_fmus["double_integrator_me"])):
        scenario = dataclasses.replace(base, plant=dataclasses.replace(base.plant, fmu=fmu),
                                       controller=base.controller.changed(kind),
                                       vehicle=dataclasses.replace(base.vehicle, v_max=1.4))
        result = runtime.run_route(scenario, tmp_path / name, figures=False)
        assert result.status is ExitStatus.GOAL, (name, result.fault)
        folders[name] = result.folder
    assert (folders["fmi3"] / "trace.parquet").read_bytes() == (folders["cs"] / "trace.parquet").read_bytes()
    cs, me = positions(folders["cs"]), positions(folders["me"])
    assert cs.shape == me.shape
    extent = float(np.max(np.array(base.environment.shape) * base.environment.cell_size))
    tolerance = rounding_tolerance(scenario.controller.law(), base.run.dt, len(cs), extent)
    assert tolerance < 1e-10  # the derivation gives a rounding-sized bound, not a loose one
    assert np.max(np.abs(cs - me)) <= tolerance


# ---- replay onto another FMU --------------------------------------------------------------------------------


def comparison_of(capsys, run_dir: Path, fmu: Path, maps: list[str]) -> dict:
    assert replay.main(run_dir, fmu, maps) == 0, capsys.readouterr().err
    out = capsys.readouterr().out
    folder = Path(re.search(r"^replay folder: (.*)$", out, re.MULTILINE).group(1))
    assert "position difference: max" in out
    return json.loads((folder / "comparison.json").read_text())


def test_replay_of_a_quadrotor_run_onto_the_foreign_fmu(quadrotor_fmu, swap_fmus, tmp_path, capsys):
    run = runtime.run_route(load(L_TURN), tmp_path, figures=False)
    assert run.status is ExitStatus.GOAL
    maps = [f"{c}={n}" for c, n in FOREIGN_MAP.items()]
    placed = comparison_of(capsys, run.folder, swap_fmus["lagged_point"], maps)
    assert placed["model_name"] == "lagged_point"
    assert placed["variables"] == FOREIGN_MAP
    assert placed["compared_states"] == placed["commands"] > 1000
    assert placed["identical"] is False
    # the lag plant follows the same u_a as the quadrotor closely, but not exactly
    assert 0.0 < placed["max_position_difference_m"] < 0.05
    # onto the FMU that cannot be placed: compared in the shifted frame, so the same difference
    unplaced = comparison_of(capsys, run.folder, swap_fmus["lagged_point_unplaced"],
                             [f"{c}={n}" for c, n in MOTION_MAP.items()])
    assert unplaced["frame_offset_m"] == pytest.approx(list(start_of(load(L_TURN)) - LAGGED_POINT_START))
    assert unplaced["max_position_difference_m"] == pytest.approx(placed["max_position_difference_m"], abs=1e-9)


def test_replay_reuses_the_runs_map_where_the_target_has_those_names(swap_fmus, tmp_path, capsys):
    scenario = load(scenario_with(tmp_path, L_TURN, swap_fmus["lagged_point"], toml_map(FOREIGN_MAP)))
    run = runtime.run_route(scenario, tmp_path, figures=False)
    same = comparison_of(capsys, run.folder, swap_fmus["lagged_point"], [])
    assert same["identical"] is True
    # the unplaced FMU has the motion names but no start_*: those entries are left out, and it still binds
    other = comparison_of(capsys, run.folder, swap_fmus["lagged_point_unplaced"], [])
    assert other["variables"] == MOTION_MAP
    assert other["max_position_difference_m"] < 1e-9


# ---- a bad map: exit 2 and one line ---------------------------------------------------------------------------


def rezip(source: Path, target: Path, old: str, new: str) -> Path:
    """A copy of an FMU whose modelDescription.xml has `old` replaced by `new` (once)."""
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            if item.filename == "modelDescription.xml":
                assert old.encode() in data
                data = data.replace(old.encode(), new.encode(), 1)
            dst.writestr(item, data)
    return target


def plant_refuses(fmu: Path, *args: str) -> str:
    """Run the plant process; it must exit 2 with nothing on stdout and one line on stderr, returned."""
    result = subprocess.run([sys.executable, "-m", "plant_fmu", "--fmu", str(fmu), "--port", "0", *args],
                            capture_output=True, text=True, timeout=WAIT_S)
    assert result.returncode == 2, result
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def maps(names: dict[str, str]) -> list[str]:
    return [arg for c, n in names.items() for arg in ("--map", f"{c}={n}")]


@pytest.mark.parametrize(("change", "expected"), [
    ({"y": "pos_x"}, r"y = 'pos_x': not one-to-one: x is bound to pos_x too"),
    ({"vx": "acc_x", "ax_cmd": "acc_y", "ay_cmd": "acc_x"},
     r"vx = 'acc_x': wrong causality: a contract output needs an FMU output, found acc_x with causality input"),
    ({"ax_cmd": "pos_x", "x": "acc_x"},
     r"ax_cmd = 'pos_x': wrong causality: a contract input needs an FMU input, found pos_x with causality output"),
    ({"x0": "pos_y"}, r"x0 = 'pos_y': wrong causality: an initial-state name needs an FMU parameter, found pos_y "
                      r"with causality output"),
    ({"x0": "start_q"}, r"x0 = 'start_q': unknown name: the FMU has no variable start_q"),
    ({"wingspan": "tau"}, r"wingspan = 'tau': unknown contract name"),
    ({"vz": "speed_z"}, r"lacks required variable\(s\): vz \(mapped to speed_z\)"),
])
def test_a_bad_map_exits_2_with_one_line_naming_the_variable_and_the_rule(swap_fmus, change, expected):
    line = plant_refuses(swap_fmus["lagged_point"], *maps({**FOREIGN_MAP, **change}))
    assert line.startswith("plant_fmu: ") and "lagged_point.fmu" in line
    assert re.search(expected, line), line


def test_a_map_onto_a_non_real_variable_is_refused(swap_fmus, tmp_path):
    fmu = rezip(swap_fmus["lagged_point"], tmp_path / "integer_start.fmu",
                '<Real unit="m" start="-1.0"/>', '<Integer start="-1"/>')
    line = plant_refuses(fmu, *maps(FOREIGN_MAP))
    assert "x0 = 'start_x': not Real: expected a Real (FMI 3.0: Float64), found start_x of type Integer" in line


@pytest.mark.parametrize("version", ["1.0", "4.0"])
def test_an_fmi_version_we_do_not_read_is_named(double_integrator_fmu, tmp_path, version):
    fmu = rezip(double_integrator_fmu, tmp_path / f"fmi{version}.fmu", 'fmiVersion="2.0"', f'fmiVersion="{version}"')
    line = plant_refuses(fmu)
    assert f"FMI version {version} is not read by this plant" in line and "FMI 3.0 co-simulation" in line


def test_an_fmi2_model_description_that_declares_fmi3_names_fmi3(double_integrator_fmu, tmp_path):
    fmu = rezip(double_integrator_fmu, tmp_path / "declares3.fmu", 'fmiVersion="2.0"', 'fmiVersion="3.0"')
    line = plant_refuses(fmu)
    assert "not a readable FMI 3.0 model description" in line


@pytest.mark.parametrize("item", ["x", "=pos_x", "x=", "x=pos_x --map x=pos_y"])
def test_a_malformed_map_item_exits_2(double_integrator_fmu, item):
    line = plant_refuses(double_integrator_fmu, *[a for part in item.split(" --map ") for a in ("--map", part)])
    assert line.startswith("plant_fmu: --map: ")


def test_the_scenario_takes_every_contract_name_and_refuses_a_map_that_is_not_one_to_one(swap_fmus, tmp_path):
    every = {name: f"fmu_{name}" for name in CONTRACT_NAMES}
    assert load(scenario_with(tmp_path, L_TURN, swap_fmus["lagged_point"], toml_map(every))).plant.variables == every
    with pytest.raises(ScenarioError, match=r"plant\.variables\.y.*one-to-one.*'pos_x', which x maps to too"):
        load(scenario_with(tmp_path, L_TURN, swap_fmus["lagged_point"], toml_map({"x": "pos_x", "y": "pos_x"})))


def test_a_run_with_a_wrong_causality_map_is_exit_2_with_one_line(swap_fmus, tmp_path):
    swapped = {**FOREIGN_MAP, "vx": "acc_x", "ax_cmd": "vel_x"}
    path = scenario_with(tmp_path, L_TURN, swap_fmus["lagged_point"], toml_map(swapped))
    result = subprocess.run([sys.executable, "-m", "planner_controller", "run", str(path), "--out", str(tmp_path)],
                            capture_output=True, text=True, timeout=WAIT_S)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "vx = 'acc_x': wrong causality" in lines[0]


# ---- inspect, and the help texts ------------------------------------------------------------------------------


def inspect(fmu: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "plant_fmu", "inspect", str(fmu)], capture_output=True, text=True,
                          timeout=WAIT_S)


def proposed_block(stdout: str) -> str:
    """The lines after `[plant.variables]`: the proposal as printed."""
    return stdout.split("[plant.variables]\n", 1)[1]


@pytest.mark.parametrize("name", ["lagged_point", "lagged_point_unplaced"])
def test_inspect_proposes_a_map_that_flies_when_pasted_into_a_scenario(swap_fmus, tmp_path, name):
    shown = inspect(swap_fmus[name])
    assert shown.returncode == 0, shown.stderr
    assert "FMI 2.0 co-simulation" in shown.stdout
    for line in ("acc_x     input      Real  m/s2", "start_x   parameter  Real  m     -1.0"):
        assert line in shown.stdout or name == "lagged_point_unplaced"
    block = proposed_block(shown.stdout)
    assert "# this map binds the FMU" in block
    scenario = load(scenario_with(tmp_path, L_TURN, swap_fmus[name], block))
    expected = FOREIGN_MAP if name == "lagged_point" else MOTION_MAP
    assert dict(scenario.plant.variables) == expected
    result = runtime.run_route(scenario, tmp_path, figures=False)
    assert result.status is ExitStatus.GOAL, result.fault
    assert np.allclose(positions(result.folder)[1], start_of(scenario), atol=1e-3)


def test_inspect_names_the_kind_of_each_variant_and_refuses_what_it_cannot_read(swap_fmus, tmp_path):
    assert "FMI 3.0 co-simulation (fmiVersion 3.0)" in inspect(swap_fmus["double_integrator_fmi3"]).stdout
    me = inspect(swap_fmus["double_integrator_me"]).stdout
    assert "FMI 2.0 Model Exchange" in me and "# bound by their own names: ax_cmd" in me
    bad = inspect(rezip(swap_fmus["double_integrator_me"], tmp_path / "v1.fmu", 'fmiVersion="2.0"',
                        'fmiVersion="1.0"'))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "FMI version 1.0" in bad.stderr


@pytest.mark.parametrize("command", [["plant_fmu"], ["plant_fmu", "inspect"], ["planner_controller", "run"],
                                     ["planner_controller", "replay"], ["planner_controller", "tune"]])
def test_help_lists_every_contract_name(command):
    shown = subprocess.run([sys.executable, "-m", *command, "--help"], capture_output=True, text=True,
                           timeout=WAIT_S)
    assert shown.returncode == 0
    text = " ".join(shown.stdout.split())
    for name in CONTRACT_NAMES:
        assert re.search(rf"(?<![\w]){name}(?![\w])", text), (command, name)


# ---- generated cases: the map check and the proposal against oracles written from the contract -------------


@dataclasses.dataclass(frozen=True)
class Var:
    """A variable description as fmpy gives it (the attributes check_map and propose read)."""

    name: str
    causality: str
    type: str = "Real"
    valueReference: int = 0  # noqa: N815 (fmpy's name)
    unit: str | None = None
    shape: tuple = ()


ROLES = {"ax_cmd": ("acceleration", "x", "input"), "ay_cmd": ("acceleration", "y", "input"),
         "az_cmd": ("acceleration", "z", "input"), "x": ("position", "x", "output"),
         "y": ("position", "y", "output"), "z": ("position", "z", "output"), "vx": ("velocity", "x", "output"),
         "vy": ("velocity", "y", "output"), "vz": ("velocity", "z", "output"),
         "x0": ("position", "x", "parameter"), "y0": ("position", "y", "parameter"),
         "z0": ("position", "z", "parameter"), "vx0": ("velocity", "x", "parameter"),
         "vy0": ("velocity", "y", "parameter"), "vz0": ("velocity", "z", "parameter")}
UNIT_OF = {"position": "m", "velocity": "m/s", "acceleration": "m/s2"}


@st.composite
def naming_schemes(draw):
    """A foreign FMU's names for the 15 motion and start names: words, separators, axis styles, case."""
    quantity_word = {"position": draw(st.sampled_from(["pos", "position", "p"])),
                     "velocity": draw(st.sampled_from(["vel", "velocity", "speed", "v"])),
                     "acceleration": draw(st.sampled_from(["acc", "accel", "acceleration", "u"]))}
    separator = draw(st.sampled_from(["_", ".", ""]))
    axis_style = draw(st.sampled_from([{"x": "x", "y": "y", "z": "z"}, {"x": "1", "y": "2", "z": "3"}]))
    initial_word = draw(st.sampled_from(["start", "init", "initial"]))
    camel = draw(st.booleans())
    with_units = draw(st.booleans())

    def join(*parts: str) -> str:
        if camel:
            return parts[0] + "".join(p[:1].upper() + p[1:] for p in parts[1:])
        return (separator or "_").join(parts)

    names = {}
    for contract, (quantity, axis, causality) in ROLES.items():
        parts = [quantity_word[quantity], axis_style[axis]]
        if causality == "parameter":
            parts.insert(0, initial_word)
        names[contract] = join(*parts)
    extras = [Var("mass", "parameter", unit="kg"), Var("mode", "parameter", type="Integer")]
    variables = [Var(names[c], ROLES[c][2], valueReference=i, unit=UNIT_OF[ROLES[c][0]] if with_units else None)
                 for i, c in enumerate(ROLES)]
    order = draw(st.permutations(range(len(variables) + len(extras))))
    pool = variables + extras
    return names, [pool[i] for i in order], with_units


@settings(max_examples=150, deadline=None)
@given(naming_schemes())
def test_propose_recovers_a_generated_naming_scheme(scheme):
    names, variables, with_units = scheme
    proposal = propose(variables)
    # "p_1" (position, axis 1) and "v_1" are unambiguous; without units some words say nothing of the quantity
    # ("p" alone is a position by the short-form rule only when fused, as in "px"), so check what must hold:
    # every proposed name is the generator's, and with units every motion and start name is found
    for contract, name in proposal.names.items():
        assert names[contract] == name, (contract, name, names)
    if with_units:
        assert set(proposal.names) == set(ROLES), (proposal, names)
    assert len(set(proposal.names.values())) == len(proposal.names)


@settings(max_examples=200, deadline=None)
@given(st.data())
def test_check_map_accepts_exactly_the_maps_the_contract_allows(data):
    """Oracle: a map binds iff every key is a contract name, every value names an FMU variable of the key's
    causality and Real type, and no two contract names end up on one variable."""
    causality = {**dict.fromkeys(("ax_cmd", "ay_cmd", "az_cmd", "yaw_cmd"), "input"),
                 **dict.fromkeys(("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "p", "q", "r", "thrust"),
                                 "output"),
                 **dict.fromkeys(("x0", "y0", "z0", "vx0", "vy0", "vz0", "psi0"), "parameter")}
    fmu_names = [f"v{i}" for i in range(12)]
    variables = [Var(n, data.draw(st.sampled_from(["input", "output", "parameter", "local"])),
                     data.draw(st.sampled_from(["Real", "Real", "Real", "Integer"])), i)
                 for i, n in enumerate(fmu_names)]
    keys = data.draw(st.lists(st.sampled_from([*causality, "wingspan"]), min_size=9, max_size=14, unique=True))
    names = {k: data.draw(st.sampled_from([*fmu_names, "absent"])) for k in keys}
    by_name = {v.name: v for v in variables}
    required = ("ax_cmd", "ay_cmd", "az_cmd", "x", "y", "z", "vx", "vy", "vz")
    fits = all(k in causality and names[k] in by_name and by_name[names[k]].causality == causality[k]
               and by_name[names[k]].type == "Real" for k in keys)
    one_to_one = len(set(names.values())) == len(names)
    complete = all(r in names for r in required)  # no FMU variable carries a contract name by itself
    try:
        binding = check_map(variables, names)
    except (MapError, Missing):
        assert not (fits and one_to_one and complete)
    else:
        assert fits and one_to_one and complete
        assert binding.names == names


def test_the_command_line_flies_an_unplaced_fmu_with_map_options(swap_fmus, tmp_path):
    """`run --fmu F --map ...`: the map from the command line over a scenario that has none."""
    text = (REPO / "scenarios" / "routes" / "01_straight.toml").read_text().replace("v_max = 0.6", "v_max = 1.4")
    path = tmp_path / "straight.toml"
    path.write_text(text)
    result = subprocess.run([sys.executable, "-m", "planner_controller", "run", str(path), "--out", str(tmp_path),
                             "--fmu", str(swap_fmus["lagged_point_unplaced"]), *maps(MOTION_MAP)],
                            capture_output=True, text=True, timeout=WAIT_S)
    assert result.returncode == 0, result.stderr
    assert "frame       the FMU cannot be placed" in result.stdout
    folder = Path(re.search(r"^run folder: (.*)$", result.stdout, re.MULTILINE).group(1))
    m = json.loads((folder / "metrics.json").read_text())
    scenario = load(path)
    assert m["completed"] is True
    assert m["frame_offset_m"] == pytest.approx(list(start_of(scenario) - LAGGED_POINT_START))
    goal = np.array(cell_center(scenario.route[-1], scenario.environment.cell_size))
    assert np.all(np.abs(positions(folder)[-1] - goal) < 0.5 * scenario.environment.cell_size)


@pytest.mark.parametrize(("name", "tolerance"), [("double_integrator_fmi3", 1e-12), ("double_integrator_me", 1e-6)])
def test_fmpy_itself_simulates_each_variant(swap_fmus, name, tolerance):
    """An importer other than ours: fmpy's simulate_fmu (CVode for Model Exchange, at relative tolerance 1e-8
    on a state of order 1, so 1e-6 m is wide) runs r'' = 1 from rest to r(1 s) = 0.5 m."""
    from fmpy import simulate_fmu

    columns = [("time", np.float64), ("ax_cmd", np.float64), ("ay_cmd", np.float64), ("az_cmd", np.float64)]
    inputs = np.array([(0.0, 1.0, 0.0, 0.0), (1.0, 1.0, 0.0, 0.0)], dtype=columns)
    result = simulate_fmu(str(swap_fmus[name]), stop_time=1.0, output_interval=0.005, input=inputs,
                          output=["x", "vx"], relative_tolerance=1e-8)
    assert result["x"][-1] == pytest.approx(0.5, abs=tolerance)
    assert result["vx"][-1] == pytest.approx(1.0, abs=tolerance)
