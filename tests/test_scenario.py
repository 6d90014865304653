"""Scenario files: the shipped scenarios, the loader's one-line errors, gains files, the laws they build."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from planner_controller.control.interface import DEFAULT_ALPHA, DEFAULT_K, DEFAULT_U_MAX, AsrInterface, PdController
from planner_controller.control.kinematic import fly
from planner_controller.control.laws import PD_TABLE_1
from planner_controller.control.vector_field import Route
from planner_controller.grid import cell_center
from planner_controller.scenario import (
    DEFAULT_FMU,
    ControllerSpec,
    RunSpec,
    Scenario,
    ScenarioError,
    load,
)

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
ALL_FILES = sorted(SCENARIOS.rglob("*.toml"))
ROUTE_FILES = sorted((SCENARIOS / "routes").glob("*.toml"))
APPENDIX_A = [f for f in ROUTE_FILES if f.name[:2].isdigit()]
MISSIONS = ("surveillance", "narrow_passage", "fine_area", "trap")
MISSION_FILES = [SCENARIOS / f"{name}.toml" for name in MISSIONS]
SWEEP_SLOWEST = 0.3  # m/s, the slowest v_max of the tracking-error sweeps; durations must suffice at it
F8 = "GF photo & G(photo -> X upload) & G(upload -> X photo)"


def _ids(files: list[Path]) -> list[str]:
    return [str(f.relative_to(SCENARIOS)) for f in files]


# ---- the shipped scenarios -------------------------------------------------------------------------------


def test_the_scenario_folder_holds_the_routes_of_this_issue():
    assert len(APPENDIX_A) == 10
    assert {f.name for f in ROUTE_FILES} - {f.name for f in APPENDIX_A} == {"comparison.toml"}
    assert (SCENARIOS / "narrow_passage_route.toml") in ALL_FILES


def test_the_scenario_folder_holds_the_missions_of_issue_5():
    assert set(MISSION_FILES) <= set(ALL_FILES)
    assert {f for f in ALL_FILES if load(f).mission is not None} == set(MISSION_FILES)


@pytest.mark.parametrize("path", ALL_FILES, ids=_ids(ALL_FILES))
def test_every_shipped_scenario_loads(path):
    scenario = load(path)
    assert scenario.text == path.read_text()
    assert scenario.controller.kind == "asr" and scenario.plant.fmu == DEFAULT_FMU
    assert (scenario.route is None) == (scenario.mission is not None)  # exactly one of the two
    if scenario.mission is not None:
        return
    assert scenario.vehicle.start == scenario.route[0]
    # The duration covers the route at the slowest sweep speed: 0.8 v_max along each cell, plus 10 s.
    assert scenario.run.duration >= len(scenario.route) / (0.8 * SWEEP_SLOWEST) + 10.0


@pytest.mark.parametrize("path", APPENDIX_A, ids=_ids(APPENDIX_A))
def test_appendix_a_routes_start_at_3_1_2_with_unit_cells(path):
    scenario = load(path)
    assert scenario.route[0] == (3, 1, 2)
    assert scenario.environment.cell_size == 1.0
    assert scenario.vehicle.v_max == 0.6


def test_the_surveillance_mission_is_the_thesiss():
    scenario = load(SCENARIOS / "surveillance.toml")
    env, mission = scenario.environment, scenario.mission
    assert dict(env.global_requests) == {"photo": {(3, 1, 2)}, "upload": {(9, 13, 5)}}
    local = {r.name: (r.cell, r.priority) for r in env.local_requests}
    assert local == {"assist": ((5, 10, 1), 1), "extinguish": ((7, 8, 1), 0)}
    assert mission.formula == F8 and mission.local == "(extinguish|assist)*"
    assert (mission.cycles, mission.fallback, mission.fine_resolution) == (2, True, True)
    assert scenario.vehicle.start == (3, 1, 2) and scenario.vehicle.v_max == 0.6
    # Both local requests appear during the first leg, the less urgent one first.
    appear = {r.name: r.appear_t for r in env.local_requests}
    assert 0 < appear["assist"] < appear["extinguish"] < 30.0
    assert env.shape == (14, 16, 8) and env.obstacle_boxes


@pytest.mark.parametrize(("name", "v_max", "fine"), [
    ("narrow_passage", 0.8, 0), ("fine_area", 0.6, 2), ("trap", 0.6, 0)])
def test_the_other_missions(name, v_max, fine):
    scenario = load(SCENARIOS / f"{name}.toml")
    assert scenario.vehicle.v_max == v_max and len(scenario.environment.fine_regions) == fine
    assert scenario.mission.fallback is True and scenario.mission.cycles == 1


def test_the_fine_area_slot_is_the_only_way_through_the_wall():
    env = load(SCENARIOS / "fine_area.toml").environment
    wall = [(x, y, z) for x in (6, 7) for y in range(9) for z in range(5)]
    assert [c for c in wall if env.is_free(c)] == []  # closed at coarse resolution
    slots = {r.cell: {(a, b, c) for a in range(3) for b in range(3) for c in range(3)} - r.obstacles
             for r in env.fine_regions}
    assert slots == {(6, 4, 2): {(0, 1, 1), (1, 1, 1), (2, 1, 1)},
                     (7, 4, 2): {(0, 1, 1), (1, 1, 1), (1, 1, 2), (2, 1, 2)}}


def _steps(route: tuple[tuple[int, int, int], ...]) -> list[tuple[int, ...]]:
    return [tuple(b - a for a, b in zip(p, q, strict=True)) for p, q in zip(route, route[1:], strict=False)]


def _turns(route: tuple[tuple[int, int, int], ...]) -> int:
    steps = _steps(route)
    return sum(a != b for a, b in zip(steps, steps[1:], strict=False))


def _route(name: str) -> tuple[tuple[int, int, int], ...]:
    (path,) = [f for f in ROUTE_FILES if name in f.stem]
    return load(path).route


def test_the_routes_are_the_shapes_their_names_promise():
    assert _turns(_route("straight")) == 0
    assert _turns(_route("l_turn")) == 1
    u_turn = _steps(_route("u_turn"))
    assert u_turn[0] == tuple(-s for s in u_turn[-1])  # leaves along +y, comes back along -y
    zigzag = _route("zigzag")
    assert _turns(zigzag) == len(zigzag) - 2  # a turn in every cell between the ends
    spiral = _route("spiral")
    heights = [c[2] for c in spiral]
    assert heights == sorted(heights) and heights[-1] - heights[0] >= 4
    footprint = [c[:2] for c in spiral]
    assert len(set(footprint)) < len(footprint)  # it winds over its own footprint
    stairs = [c[2] for c in _route("staircase")]
    top = stairs.index(max(stairs))
    assert stairs[: top + 1] == sorted(stairs[: top + 1])
    assert stairs[top:] == sorted(stairs[top:], reverse=True)
    assert stairs[0] == stairs[-1] < max(stairs)
    loop = _route("square_loop")
    assert loop[0] == loop[-1] and len(set(loop)) == len(loop) - 1 and _turns(loop) == 3
    assert Route(loop, v_max=0.6).cells == loop  # a closed loop is a valid route
    corners = _steps(_route("corners_3d"))
    assert {tuple(abs(s) for s in step) for step in corners} == {(1, 0, 0), (0, 1, 0), (0, 0, 1)}
    comparison = _route("comparison")
    assert 12 <= len(comparison) <= 20 and _turns(comparison) >= 5
    assert comparison[-1][2] > comparison[0][2]  # it rises


ROUTED = [f for f in ALL_FILES if load(f).route is not None]


@pytest.mark.parametrize("path", ROUTED, ids=_ids(ROUTED))
def test_the_kinematic_model_flies_every_route_through_exactly_its_cells(path):
    scenario = load(path)
    h, dt = scenario.environment.cell_size, scenario.run.dt
    n_steps = round(scenario.run.duration / dt)
    # At the scenario's speed the hover field brings z onto the last centre.
    route = Route(scenario.route, v_max=scenario.vehicle.v_max, h=h)
    flown = fly(route, cell_center(scenario.route[0], h), dt, n_steps)
    assert flown.cells(h) == list(scenario.route)
    np.testing.assert_allclose(flown.z[-1], cell_center(scenario.route[-1], h), atol=1e-9)
    # At the slowest sweep speed the same cells are flown and the last cell is reached with 10 s to spare.
    slow = Route(scenario.route, v_max=SWEEP_SLOWEST, h=h)
    flown = fly(slow, cell_center(scenario.route[0], h), dt, n_steps)
    assert flown.cells(h) == list(scenario.route)
    arrival = int(np.argmax(flown.index == len(slow) - 1)) * dt
    assert flown.index[-1] == len(slow) - 1 and arrival <= scenario.run.duration - 10.0
    assert np.linalg.norm(flown.z[-1] - slow.goal) < 0.01 * h


def test_the_narrow_passage_walls_stand_beside_every_route_cell():
    scenario = load(SCENARIOS / "narrow_passage_route.toml")
    env, route = scenario.environment, scenario.route
    assert env.obstacles and env.obstacle_boxes  # both ways of placing obstacles are used
    assert _turns(route) == 2
    on_route = set(route)
    # Every in-plane neighbour (diagonals included) of a route cell is an obstacle, but for the corridor's
    # entrance behind the start and its exit past the goal: cutting a corner means entering an obstacle.
    around = {(c[0] + dx, c[1] + dy, c[2]) for c in route for dx in (-1, 0, 1) for dy in (-1, 0, 1)}
    beside = around - on_route
    open_cells = {c for c in beside if env.is_free(c)}
    assert open_cells == {(3, 0, 2), (8, 12, 2)}
    for corner in ((4, 5, 2), (7, 7, 2)):  # the inner corners of the two turns
        assert corner in env.obstacles


# ---- bad files ------------------------------------------------------------------------------------------

ENVIRONMENT = """shape = [14, 16, 8]
obstacles = [[5, 1, 2]]
obstacle_boxes = [{lo = [6, 3, 0], hi = [7, 4, 3]}]"""


def scenario_text(top: str = "", environment: str = ENVIRONMENT, route: str = "[[3, 1, 2], [4, 1, 2]]",
                  rest: str = "") -> str:
    return f'name = "bad"\n{top}\n[environment]\n{environment}\n\n[route]\ncells = {route}\n\n{rest}\n'


def bad(case_id: str, text: str | bytes, field_path: str, expected: str, found: str,
        gains: str | None = None) -> pytest.param:
    """A bad-file case: scenario.toml (and gains.toml, which is the file named when given)."""
    files = {"scenario.toml": text} | ({"gains.toml": gains} if gains is not None else {})
    named = "gains.toml" if gains is not None else "scenario.toml"
    return pytest.param(files, named, field_path, expected, found, id=case_id)


WITH_GAINS = scenario_text(rest='[controller]\ngains = "gains.toml"')
BAD_FILES = [
    bad("unknown top-level key", scenario_text(top='colour = "red"'),
        "colour", "one of the keys name, description", "an unknown key"),
    bad("unknown key in a section", scenario_text(rest="[vehicle]\nv_max = 0.6\nspeed = 1.0"),
        "vehicle.speed", "one of the keys start, v_max", "an unknown key"),
    bad("wrong type", scenario_text(rest='[vehicle]\nv_max = "fast"'),
        "vehicle.v_max", "a speed in [0.001, 50] m/s", "string 'fast'"),
    bad("negative speed", scenario_text(rest="[vehicle]\nv_max = -0.6"),
        "vehicle.v_max", "a speed in [0.001, 50] m/s", "number -0.6"),
    bad("route cell out of bounds", scenario_text(route="[[3, 1, 2], [3, 0, 2], [3, -1, 2]]"),
        "route.cells[2]", "a cell inside the grid [14, 16, 8]", "[3, -1, 2]"),
    bad("route through an obstacle cell", scenario_text(route="[[3, 1, 2], [4, 1, 2], [5, 1, 2]]"),
        "route.cells[2]", "a free cell", "[5, 1, 2], an obstacle of environment.obstacles"),
    bad("route through an obstacle box", scenario_text(route="[[6, 2, 2], [6, 3, 2]]"),
        "route.cells[1]", "a free cell", "[6, 3, 2], inside environment.obstacle_boxes[0]"),
    bad("non-adjacent route cells", scenario_text(route="[[3, 1, 2], [4, 2, 2]]"),
        "route.cells[1]", "a cell sharing a face with route.cells[0] [3, 1, 2]", "[4, 2, 2]"),
    bad("route revisiting a cell mid-way",
        scenario_text(route="[[3, 1, 2], [4, 1, 2], [3, 1, 2], [3, 2, 2]]"),
        "route.cells[2]", "a cell not visited before", "[3, 1, 2], already route.cells[0]"),
    bad("FMU file missing", scenario_text(rest='[plant]\nfmu = "missing.fmu"'),
        "plant.fmu", "an existing FMU file", "missing.fmu (no such file)"),
    bad("bad TOML syntax", 'name = "bad\n[environment]\nshape = [14, 16, 8]\n',
        "(syntax)", "valid TOML", "line 1"),
    bad("not UTF-8", b'name = "caf\xe9"\n', "(file)", "UTF-8 text", "byte 0xe9"),
    bad("bad controller kind", scenario_text(rest='[controller]\nkind = "lqr"'),
        "controller.kind", "one of 'asr', 'pd'", "string 'lqr'"),
    bad("v_slow above v_max", scenario_text(rest="[vehicle]\nv_max = 0.6\nv_slow = 0.9"),
        "vehicle.v_slow", "a speed <= vehicle.v_max (0.6 m/s)", "number 0.9"),
    bad("missing [environment]", 'name = "bad"\n[route]\ncells = [[3, 1, 2]]\n',
        "environment", "an [environment] section", "nothing"),
    bad("missing [route]", f'name = "bad"\n[environment]\n{ENVIRONMENT}\n',
        "route", "a [route] section", "nothing"),
    bad("bad mode", scenario_text(rest='[run]\nmode = "fast"'),
        "run.mode", "one of 'lockstep', 'realtime'", "string 'fast'"),
    bad("missing gains file", scenario_text(rest='[controller]\ngains = "nope.toml"'),
        "controller.gains", "an existing gains file", "nope.toml (no such file)"),
    bad("gains file with an unknown key", WITH_GAINS,
        "controller.ki_xy", "one of the keys kind, u_max", "an unknown key",
        gains="[controller]\nkp_xy = 1.0\nki_xy = 0.1\n"),
    bad("gains file with a bad value", WITH_GAINS,
        "alpha", "a number in [0.001, 1000]", "number -1.0", gains="alpha = -1.0\n"),
    bad("gains file with a stray table", WITH_GAINS,
        "vehicle", "one of the keys controller", "an unknown key",
        gains="[controller]\nk = 2.0\n[vehicle]\nv_max = 1.0\n"),
    bad("obstacle box lo above hi",
        scenario_text(environment="shape = [14, 16, 8]\nobstacle_boxes = [{lo = [6, 3, 3], hi = [7, 4, 0]}]"),
        "environment.obstacle_boxes[0]", "lo <= hi on every axis", "lo [6, 3, 3], hi [7, 4, 0]"),
    bad("grid too large", scenario_text(environment="shape = [100000, 100000, 100000]"),
        "environment.shape", "a grid of at most 1000000 cells", "[100000, 100000, 100000]"),
    bad("name too long for a run folder", scenario_text().replace('"bad"', '"' + "n" * 300 + '"'),
        "name", "a printable string of 1 to 64 characters", "string 'nnn"),
    bad("start off the route", scenario_text(rest="[vehicle]\nstart = [4, 1, 2]"),
        "vehicle.start", "the first route cell [3, 1, 2]", "[4, 1, 2]"),
    bad("parameters not a table", scenario_text(rest="[plant]\nparameters = 5"),
        "plant.parameters", "a table", "number 5"),
    bad("acceleration limit beyond the protocol's cap", scenario_text(rest="[controller]\nu_max = 5000.0"),
        "controller.u_max", "an acceleration in [0.01, 1000] m/s^2", "number 5000.0"),
    bad("unknown plant configuration", scenario_text(rest='[plant]\nconfig = "stormy"'),
        "plant.config", "one of 'ideal', 'actuated', 'wind'", "string 'stormy'"),
]


REQUESTS = "global = { photo = [[3, 1, 2]], upload = [[9, 13, 5]] }"
MISSION = f'formula = "{F8}"'
ASSIST = '\n[[requests.local]]\nname = "assist"\ncell = [5, 10, 1]\nappear = 5.0\npriority = 1'
WALLED = "shape = [14, 16, 8]\nobstacle_boxes = [{lo = [7, 0, 0], hi = [7, 15, 7]}]"
FINE = "\n[[environment.fine_regions]]\ncell = {cell}\nrefinement = {refinement}\nobstacles = {obstacles}"


def mission_text(requests: str = REQUESTS, mission: str = MISSION, environment: str = ENVIRONMENT,
                 vehicle: str = "start = [3, 1, 2]", rest: str = "") -> str:
    return (f'name = "bad"\n[environment]\n{environment}\n\n[requests]\n{requests}\n\n'
            f"[mission]\n{mission}\n\n[vehicle]\n{vehicle}\n\n{rest}\n")


def upload_at(cell: str) -> str:
    return f"global = {{ photo = [[3, 1, 2]], upload = [{cell}] }}"


def fine(cell: str = "[8, 8, 2]", refinement: int = 2, obstacles: str = "[[0, 0, 0]]") -> str:
    return ENVIRONMENT + FINE.format(cell=cell, refinement=refinement, obstacles=obstacles)


BAD_MISSIONS = [
    bad("bad formula", mission_text(mission='formula = "GF photo & G(photo -> X upload"'),
        "mission.formula", "an LTL formula", "column"),
    bad("unknown proposition", mission_text(mission='formula = "GF photo & GF uplaod"'),
        "mission.formula", "propositions of requests.global (photo, upload)", "uplaod"),
    bad("unreachable request", mission_text(environment=WALLED),
        "requests.global.upload[0]", "a cell reachable from vehicle.start [3, 1, 2]",
        "[9, 13, 5], which obstacles cut off"),
    bad("overlapping global and local requests",
        mission_text(requests=REQUESTS + '\n[[requests.local]]\nname = "assist"\ncell = [9, 13, 5]'),
        "requests.local[0].cell", "a cell no other request uses",
        "[9, 13, 5], also requests.global.upload[0]"),
    bad("overlapping global requests", mission_text(requests=upload_at("[3, 1, 2]")),
        "requests.global.upload[0]", "a cell no other request uses",
        "[3, 1, 2], also requests.global.photo[0]"),
    bad("empty language", mission_text(mission='formula = "G !photo & F upload"'),
        "mission.formula", "a formula that some run of the environment satisfies", "no accepting run"),
    bad("bad local specification",
        mission_text(requests=REQUESTS + ASSIST, mission=MISSION + '\nlocal = "(assist|"'),
        "mission.local", "a regular expression over the local request names", "(assist|"),
    bad("local specification naming an unknown request",
        mission_text(requests=REQUESTS + ASSIST, mission=MISSION + '\nlocal = "(extinguish|assist)*"'),
        "mission.local", "a regular expression", "'extinguish' is not a local request"),
    bad("request on an obstacle", mission_text(requests=upload_at("[5, 1, 2]")),
        "requests.global.upload[0]", "a free cell", "[5, 1, 2], an obstacle of environment.obstacles"),
    bad("request outside the grid", mission_text(requests=upload_at("[9, 16, 5]")),
        "requests.global.upload[0]", "a cell inside the grid [14, 16, 8]", "[9, 16, 5]"),
    bad("request name that is no proposition", mission_text(requests="global = { Photo = [[3, 1, 2]] }"),
        "requests.global.Photo", "a request name matching [a-z][a-z0-9_]*", "string 'Photo'"),
    bad("local request named like a global one",
        mission_text(requests=REQUESTS + '\n[[requests.local]]\nname = "photo"\ncell = [5, 10, 1]'),
        "requests.local[0].name", "a name no global request uses", "string 'photo'"),
    bad("local request disappearing before it appears",
        mission_text(requests=REQUESTS + ASSIST + "\ndisappear = 2.0"),
        "requests.local[0].disappear", "a time after requests.local[0].appear (5 s)", "number 2.0"),
    bad("negative priority",
        mission_text(requests=REQUESTS + ASSIST.replace("priority = 1", "priority = -1")),
        "requests.local[0].priority", "an integer in [0, 1000000]", "number -1"),
    bad("local request without a cell",
        mission_text(requests=REQUESTS + '\n[[requests.local]]\nname = "fire"'),
        "requests.local[0].cell", "a value", "nothing (the key is required)"),
    bad("both a route and a mission", scenario_text(rest=f"[mission]\n{MISSION}"),
        "mission", "either a [route] or a [mission] section", "both"),
    bad("requests in a fixed-route scenario", scenario_text(rest="[requests]\nglobal = { a = [[3, 1, 2]] }"),
        "requests", "a [mission] section to go with it", "a fixed-route scenario"),
    bad("mission without a start", mission_text(vehicle="v_max = 0.6"),
        "vehicle.start", "a start cell (or a [route])", "nothing"),
    bad("mission without a formula", mission_text(mission="sensor_range = 3"),
        "mission.formula", "a string", "nothing (the key is required)"),
    bad("empty formula", mission_text(mission='formula = "  "'),
        "mission.formula", "an LTL formula", "an empty string"),
    bad("sensor range 0", mission_text(mission=MISSION + "\nsensor_range = 0"),
        "mission.sensor_range", "an integer in [1, 20] cells", "number 0"),
    bad("unknown mission key", mission_text(mission=MISSION + "\nhorizon = 3"),
        "mission.horizon", "one of the keys formula, local", "an unknown key"),
    bad("fallback not a boolean", mission_text(rest='[planner]\nfallback = "yes"'),
        "planner.fallback", "true or false", "string 'yes'"),
    bad("fine region refinement 4", mission_text(environment=fine(refinement=4)),
        "environment.fine_regions[0].refinement", "2 or 3", "number 4"),
    bad("fine obstacle outside its region", mission_text(environment=fine(obstacles="[[2, 0, 0]]")),
        "environment.fine_regions[0].obstacles[0]", "a fine cell with every index in [0, 2)", "[2, 0, 0]"),
    bad("fine region without obstacles", mission_text(environment=fine(obstacles="[]")),
        "environment.fine_regions[0].obstacles", "at least one fine obstacle cell", "an empty array"),
    bad("fine region on an obstacle", mission_text(environment=fine(cell="[5, 1, 2]")),
        "environment.fine_regions[0].cell", "a cell that is not an obstacle",
        "[5, 1, 2], an obstacle of environment.obstacles"),
    bad("request in a fine region",
        mission_text(environment=fine(), requests=upload_at("[8, 8, 2]")),
        "requests.global.upload[0]", "a free cell",
        "[8, 8, 2], the fine-resolution region environment.fine_regions[0]"),
    bad("start in a fine region", mission_text(environment=fine(cell="[3, 1, 2]")),
        "vehicle.start", "a free cell", "[3, 1, 2], the fine-resolution region environment.fine_regions[0]"),
    bad("fine region given twice", mission_text(environment=fine() + FINE.format(
        cell="[8, 8, 2]", refinement=3, obstacles="[[1, 1, 1]]")),
        "environment.fine_regions[1].cell", "a cell no other fine region uses",
        "[8, 8, 2], also environment.fine_regions[0]"),
    bad("the request the start cannot reach is the one named, not the other of the pair",
        mission_text(environment=WALLED, vehicle="start = [10, 1, 2]"),
        "requests.global.photo[0]", "a cell reachable from vehicle.start [10, 1, 2]",
        "[3, 1, 2], which obstacles cut off"),
    bad("a cell repeated in one request", mission_text(requests=upload_at("[9, 13, 5], [9, 13, 5]")),
        "requests.global.upload[1]", "a cell no other request uses", "[9, 13, 5], also requests.global.upload[0]"),
]


@pytest.mark.parametrize(("files", "named", "field_path", "expected", "found"), BAD_FILES + BAD_MISSIONS)
def test_a_bad_file_gets_a_one_line_error_naming_file_field_expected_and_found(
        tmp_path, files, named, field_path, expected, found):
    for name, content in files.items():
        (tmp_path / name).write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(ScenarioError) as caught:
        checked(tmp_path / "scenario.toml")
    err, message = caught.value, str(caught.value)
    assert "\n" not in message and "\r" not in message
    assert err.file == str(tmp_path / named) and err.field_path == field_path
    assert message.startswith(f"{tmp_path / named}: {field_path}: expected ")
    assert expected in err.expected and found in err.found
    assert f"expected {err.expected}, found {err.found}" in message


def test_line_breaks_in_a_value_are_escaped_so_the_message_stays_one_line(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text(rest='[plant]\nfmu = "two\\nlines.fmu"'))
    with pytest.raises(ScenarioError, match=r"two\\nlines\.fmu \(no such file\)") as caught:
        load(path)
    assert "\n" not in str(caught.value)


FUZZ_BASE = """name = "fuzz"
description = "every value line of this file is replaced in turn"
[environment]
shape = [14, 16, 8]
cell_size = 1.0
obstacles = [[5, 1, 2]]
obstacle_boxes = [{lo = [6, 3, 0], hi = [7, 4, 3]}]
[route]
cells = [[3, 1, 2], [4, 1, 2]]
[vehicle]
start = [3, 1, 2]
v_max = 0.6
v_slow = 0.3
yaw = 0.0
[controller]
kind = "asr"
u_max = 4.0
alpha = 1.0
k = 1.0
kp_xy = 1.061
gains = "gains.toml"
[plant]
fmu = "plant.fmu"
parameters = {mass = 1.0}
[plant.variables]
x = "pos_x"
[run]
duration = 10.0
mode = "lockstep"
dt = 0.005
hold = 1.0
"""
FUZZ_VALUES = [
    "-1", "0", "1e400", "nan", "-inf", "true", '"x"', '""', '"a\\u0000b"', '"a\\nb"', "[]", "[1, 2]",
    "[[1, 2, 3]]", "[1.5, 2, 3]", "[true, 1, 2]", "[-1, 0, 0]", "[3, 1, 2]", "[1000, 1000, 1000]", "{}",
    "{a = 1}", "{lo = [0, 0, 0]}", "1979-05-27", "12:00:00", "99999999999999999", '"' + "a" * 5000 + '"',
]


def checked(path: Path) -> Scenario:
    """A scenario loaded and, for a mission, its meaning checked as a run checks it before it flies."""
    scenario = load(path)
    scenario.compile_mission()
    return scenario


def fuzz_rejections(path, base: str, values) -> int:
    """Replace every value line of `base` by each of `values` in turn: each file either loads or gives a one-line
    ScenarioError naming the file. Returns how many were rejected (most should be: the few that load are valid)."""
    lines = base.splitlines()
    rejected = 0
    for i, line in enumerate(lines):
        if " = " not in line:
            continue
        key = line.split(" = ")[0]
        for value in values:
            path.write_text("\n".join([*lines[:i], f"{key} = {value}", *lines[i + 1:]]) + "\n")
            try:
                checked(path)
            except ScenarioError as exc:
                assert "\n" not in str(exc) and str(exc).startswith(f"{path.parent}"), (key, value, str(exc))
                rejected += 1
    return rejected


def test_no_value_in_any_field_escapes_as_anything_but_a_one_line_scenario_error(tmp_path):
    (tmp_path / "gains.toml").write_text("[controller]\nkd_xy = 0.9\n")
    (tmp_path / "plant.fmu").write_bytes(b"")
    path = tmp_path / "scenario.toml"
    path.write_text(FUZZ_BASE)
    load(path)  # the base file is valid
    assert fuzz_rejections(path, FUZZ_BASE, FUZZ_VALUES) > 500


# ---- gains files and the laws -----------------------------------------------------------------------------


@pytest.mark.parametrize("wrapped", [True, False], ids=["[controller] table", "bare keys"])
def test_a_gains_file_is_included_and_the_scenarios_own_keys_override_it(tmp_path, wrapped):
    gains = 'kind = "pd"\nkp_xy = 2.0\nkd_xy = 1.5\nkp_z = 3.0\nu_max = 6.0\n'
    (tmp_path / "tuned").mkdir()
    (tmp_path / "tuned" / "gains.toml").write_text(f"[controller]\n{gains}" if wrapped else gains)
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text(rest='[controller]\ngains = "tuned/gains.toml"\nkd_xy = 0.5\nu_max = 3.0'))
    spec = load(path).controller
    assert spec.gains_file == (tmp_path / "tuned" / "gains.toml").resolve()
    assert spec.kind == "pd"  # from the gains file
    assert (spec.params["kp_xy"], spec.params["kp_z"]) == (2.0, 3.0)  # from the gains file
    assert (spec.params["kd_xy"], spec.params["u_max"]) == (0.5, 3.0)  # the scenario's own keys win
    assert spec.params["kd_z"] == PD_TABLE_1["kd_z"]  # in neither file: Table 1


def test_paths_are_relative_to_the_scenario_not_the_working_directory(tmp_path, monkeypatch):
    (tmp_path / "fmus").mkdir()
    (tmp_path / "fmus" / "other.fmu").write_bytes(b"")
    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text(rest='[plant]\nfmu = "fmus/other.fmu"\nparameters = {mass = 1.2}\n'
                                       '[plant.variables]\nx = "pos.x"'))
    monkeypatch.chdir(tmp_path / "fmus")
    plant = load(path).plant
    assert plant.fmu == (tmp_path / "fmus" / "other.fmu").resolve()
    assert dict(plant.parameters) == {"mass": 1.2} and dict(plant.variables) == {"x": "pos.x"}


def test_defaults_are_the_thesis_asr_with_table_1_gains_in_lockstep(tmp_path):
    path = tmp_path / "plain.toml"
    path.write_text('[environment]\nshape = [4, 4, 4]\n[route]\ncells = [[0, 0, 0], [0, 0, 1]]\n')
    scenario = load(path)
    assert scenario.name == "plain"  # the file's stem when there is no name
    spec = scenario.controller
    assert (spec.kind, spec.params["alpha"], spec.params["k"], spec.params["u_max"]) == (
        "asr", DEFAULT_ALPHA, DEFAULT_K, DEFAULT_U_MAX)
    assert {key: spec.params[key] for key in PD_TABLE_1} == PD_TABLE_1
    assert spec.gains_file is None
    assert scenario.plant.fmu == DEFAULT_FMU
    assert (scenario.run.mode, scenario.run.dt) == ("lockstep", 0.005)
    assert scenario.vehicle.v_slow <= scenario.vehicle.v_max


def test_law_builds_the_asr_interface_with_the_sections_parameters():
    spec = ControllerSpec(kind="asr", params={"u_max": 3.5, "alpha": 2.0, "k": 1.5, **PD_TABLE_1})
    law = spec.law()
    assert isinstance(law, AsrInterface)
    assert (law.alpha, law.k, law.u_max) == (2.0, 1.5, 3.5)
    assert law.position_gain == pytest.approx(1.5**2 * 3.0 / 8.0)
    # u_a = (k/2) v - k^2 (1 + alpha)/(4 alpha) (r - z) - k r_dot, on a small input inside the clamp.
    u = law.command(v=[0.2, 0.0, 0.0], z=[0.0, 0.0, 0.0], r=[0.1, 0.0, 0.0], r_dot=[0.0, 0.0, 0.1])
    np.testing.assert_allclose(u, [0.75 * 0.2 - 1.5**2 * 3.0 / 8.0 * 0.1, 0.0, -0.15])


def test_law_builds_the_pd_controller_with_the_sections_gains():
    spec = ControllerSpec(kind="pd", params={"u_max": 2.0, "alpha": 1.0, "k": 1.0, "kp_xy": 1.0, "kd_xy": 0.5,
                                             "kp_z": 2.0, "kd_z": 0.25})
    law = spec.law()
    assert isinstance(law, PdController)
    assert (law.kp_xy, law.kd_xy, law.kp_z, law.kd_z, law.u_max) == (1.0, 0.5, 2.0, 0.25, 2.0)
    u = law.command(v=[0.0, 0.0, 0.0], z=[0.1, 0.0, 0.2], r=[0.0, 0.0, 0.0], r_dot=[0.0, 0.2, 0.0])
    np.testing.assert_allclose(u, [0.1, -0.1, 0.4])
    assert np.linalg.norm(law.command([0, 0, 0], [10.0, 0, 0], [0, 0, 0], [0, 0, 0])) == pytest.approx(2.0)


def test_law_of_a_loaded_pd_scenario_uses_table_1(tmp_path):
    path = tmp_path / "pd.toml"
    path.write_text(scenario_text(rest='[controller]\nkind = "pd"'))
    law = load(path).controller.law()
    assert isinstance(law, PdController)
    assert {key: getattr(law, key) for key in PD_TABLE_1} == PD_TABLE_1
    assert law.u_max == DEFAULT_U_MAX


@pytest.mark.parametrize("make", [
    lambda: ControllerSpec(kind="lqr", params={"u_max": 4.0, "alpha": 1.0, "k": 1.0, **PD_TABLE_1}),
    lambda: RunSpec(duration=10.0, mode="fast", dt=0.005, hold=1.0),
], ids=["controller kind", "run mode"])
def test_specs_reject_a_choice_the_loader_would_reject(make):
    with pytest.raises(ValueError, match="must be one of"):
        make()


def test_yaw_is_bounded_to_a_half_turn(tmp_path):
    path = tmp_path / "yaw.toml"
    path.write_text(scenario_text(rest=f"[vehicle]\nyaw = {math.pi + 0.1}"))
    with pytest.raises(ScenarioError, match=r"vehicle\.yaw: expected an angle in \[-3.14159, 3.14159\] rad"):
        load(path)


# ---- missions ---------------------------------------------------------------------------------------------


def test_a_mission_gets_the_defaults_and_its_requests(tmp_path):
    path = tmp_path / "mission.toml"
    path.write_text(mission_text(requests=REQUESTS + ASSIST + "\ndisappear = 50.0"))
    scenario = load(path)
    assert scenario.route is None
    mission = scenario.mission
    assert (mission.formula, mission.local, mission.sensor_range, mission.cycles) == (F8, None, 3, 2)
    assert (mission.fallback, mission.fine_resolution) == (True, True)
    env = scenario.environment
    assert env.labels((9, 13, 5)) == {"upload"} and env.labels((3, 1, 2)) == {"photo"}
    (assist,) = env.local_requests
    assert (assist.name, assist.cell, assist.appear_t, assist.disappear_t, assist.priority) == (
        "assist", (5, 10, 1), 5.0, 50.0, 1)
    assert env.obstacles == {(5, 1, 2)}  # the [environment] is kept as it was


def test_a_bad_mission_makes_the_command_line_exit_2_with_one_line(tmp_path, capsys):
    from planner_controller import cli

    path = tmp_path / "scenario.toml"
    path.write_text(mission_text(mission='formula = "GF photo & GF uplaod"'))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "runs")]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "mission.formula" in err and "uplaod" in err
    assert not (tmp_path / "runs").exists()  # nothing was flown


MISSION_FUZZ_BASE = """name = "fuzz"
[environment]
shape = [8, 8, 4]
obstacles = [[4, 4, 1]]
[[environment.fine_regions]]
cell = [6, 6, 1]
refinement = 2
obstacles = [[0, 0, 0]]
[requests]
global = { photo = [[1, 1, 1]], upload = [[6, 1, 1]] }
[[requests.local]]
name = "assist"
cell = [3, 5, 1]
appear = 2.0
disappear = 9.0
priority = 1
[mission]
formula = "GF photo & GF upload"
local = "assist*"
sensor_range = 2
cycles = 1
[planner]
fallback = true
fine_resolution = false
patience = 4
[vehicle]
start = [1, 1, 1]
"""


def test_no_value_in_any_mission_field_escapes_as_anything_but_a_one_line_scenario_error(tmp_path):
    path = tmp_path / "scenario.toml"
    path.write_text(MISSION_FUZZ_BASE)
    load(path)  # the base file is valid
    values = [*FUZZ_VALUES, '"GF"', '"photo U"', '"F (photo"', '"assist |"', '"(assist"', "[[9, 9, 9]]"]
    assert fuzz_rejections(path, MISSION_FUZZ_BASE, values) > 550


def test_a_named_plant_configuration_gives_its_parameters_and_the_file_overrides_them(tmp_path):
    from plant_fmu.configurations import WIND

    path = tmp_path / "scenario.toml"
    path.write_text(scenario_text(rest='[plant]\nconfig = "wind"\nparameters = {wind_x = -2.0, mass = 4.5}'))
    parameters = dict(load(path).plant.parameters)
    assert parameters == {**WIND, "wind_x": -2.0, "mass": 4.5}


# ---- one validation layer: loading builds nothing the run builds again -----------------------------------


def test_loading_a_mission_scenario_imports_no_automata_library():
    """Syntax and ranges at load; Spot (and the product) only once the mission's meaning is checked."""
    code = ("import sys\nfrom planner_controller.scenario import load\n"
            "s = load('scenarios/surveillance.toml')\nassert s.mission is not None\n"
            "heavy = ('spot', 'planner_controller.planning.ltl', 'planner_controller.planning.product', 'automata')\n"
            "print(sorted(m for m in heavy if m in sys.modules))\n"
            "s.compile_mission()\nprint('spot' in sys.modules)\n")
    proc = subprocess.run([sys.executable, "-c", code], cwd=Path(__file__).parent.parent, capture_output=True,
                          text=True, timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split("\n")[:2] == ["[]", "True"]


def test_the_run_builds_the_product_once_and_hands_it_to_the_planner(monkeypatch):
    from planner_controller.flight import runtime
    from planner_controller.planning import product

    built = []
    real = product.build_product
    monkeypatch.setattr(product, "build_product", lambda *a, **k: built.append(a) or real(*a, **k))
    scenario = load(Path(__file__).parent.parent / "scenarios" / "surveillance.toml")
    assert built == []
    compiled = scenario.compile_mission()
    planner = runtime.make_planner(scenario, compiled)
    assert len(built) == 1 and planner.product is compiled.product


def test_loading_and_the_product_label_the_free_space_once(monkeypatch):
    """The loader's reach check and the product's start check are one labelling of the grid (the world's)."""
    from planner_controller.planning import environment

    grids = []
    real = environment._label
    monkeypatch.setattr(environment, "_label", lambda mask: grids.append(mask.shape) or real(mask))
    scenario = load(Path(__file__).parent.parent / "scenarios" / "surveillance.toml")
    scenario.compile_mission()
    assert grids.count(scenario.environment.shape) == 1


def test_a_mission_error_found_after_loading_names_the_source_and_the_field():
    from planner_controller import api

    data = {"environment": {"shape": [4, 4, 1]}, "requests": {"global": {"photo": [[3, 3, 0]]}},
            "mission": {"formula": "GF photo & GF uplaod"}, "vehicle": {"start": [0, 0, 0]}}
    scenario = api.load_scenario(data)
    with pytest.raises(ScenarioError) as caught:
        scenario.compile_mission()
    assert str(caught.value).startswith("<dict>: mission.formula: expected propositions of requests.global "
                                        "(photo), found ")
    assert "uplaod" in str(caught.value) and "\n" not in str(caught.value)


def _oracle_faults(shape, obstacles, start, requests):
    """Each request entry's faults, found apart from the code under test: on an obstacle, on a cell another
    entry uses, or cut off from the start (a breadth-first search over the free cells, face steps)."""
    blocked = set(obstacles)
    seen, frontier = {start}, [start]
    while frontier:
        c = frontier.pop()
        for a in range(3):
            for d in (-1, 1):
                n = tuple(c[i] + (d if i == a else 0) for i in range(3))
                if all(0 <= n[i] < shape[i] for i in range(3)) and n not in blocked and n not in seen:
                    seen.add(n)
                    frontier.append(n)
    cells = [c for entries in requests.values() for c in entries]
    faults = {}
    for name, entries in requests.items():
        for i, c in enumerate(entries):
            faults[f"requests.global.{name}[{i}]"] = {
                "a free cell": c in blocked, "a cell no other request uses": cells.count(c) > 1,
                "a cell reachable from vehicle.start": c not in blocked and c not in seen}
    return faults


@pytest.mark.parametrize("seed", range(150))
def test_random_worlds_are_refused_exactly_when_a_request_is_bad_and_the_error_names_a_bad_one(seed):
    """Seeded random grids with random obstacles and requests placed anywhere: the loader accepts a world
    exactly when the oracle finds no request on an obstacle, shared, or cut off from the start; otherwise its
    one-line error names a request entry that the oracle finds at fault in the way the error says."""
    from planner_controller import api

    rng = np.random.default_rng(seed)
    shape = tuple(int(n) for n in rng.integers(3, 7, size=3))
    cells = [(i, j, k) for i in range(shape[0]) for j in range(shape[1]) for k in range(shape[2])]
    obstacles = [cells[i] for i in rng.choice(len(cells), size=int(len(cells) * rng.uniform(0.2, 0.6)),
                                              replace=False)]
    free = [c for c in cells if c not in set(obstacles)]
    start = free[int(rng.integers(len(free)))]
    pool = free if rng.random() < 0.5 else cells  # half the worlds place requests on free cells only
    requests = {name: [pool[int(i)] for i in rng.integers(len(pool), size=int(rng.integers(1, 3)))]
                for name in ("a", "b", "c")[: int(rng.integers(1, 4))]}
    data = {"environment": {"shape": list(shape), "obstacles": [list(c) for c in obstacles]},
            "requests": {"global": {n: [list(c) for c in cs] for n, cs in requests.items()}},
            "mission": {"formula": " & ".join(f"GF {n}" for n in requests)}, "vehicle": {"start": list(start)}}
    faults = _oracle_faults(shape, obstacles, start, requests)
    if not any(any(f.values()) for f in faults.values()):
        api.load_scenario(data)
        return
    with pytest.raises(ScenarioError) as caught:
        api.load_scenario(data)
    err = caught.value
    assert "\n" not in str(err) and err.field_path in faults, str(err)
    kind = next(k for k in faults[err.field_path] if err.expected.startswith(k))
    assert faults[err.field_path][kind], str(err)
