"""Scenario files (TOML): load, validate, and turn into typed parameters of one run.

Every error a user can make is a :class:`ScenarioError` whose message is one line naming the file, the field
path, what was expected and what was found. Sections (all but ``[environment]`` optional):

``[environment]`` grid ``shape`` (cells), ``cell_size`` (m), ``obstacles`` (cells), ``obstacle_boxes``
(``{lo, hi}``, inclusive), ``[[environment.fine_regions]]`` (``cell``, ``refinement`` 2 or 3, ``obstacles``:
fine cells local to the coarse cell); ``[route]`` ``cells``, a fixed route of face-adjacent free cells;
``[mission]`` ``formula`` (LTL over the global request names), ``local`` (a regular expression over the local
request names), ``sensor_range`` (cells), ``cycles``; ``[planner]`` ``fallback``, ``fine_resolution``
(switches), ``patience`` (replans); ``[requests]`` ``global`` (name -> cells) and ``[[requests.local]]``
(``name``, ``cell``, ``appear`` and ``disappear`` in s, ``priority``: lower is more urgent); ``[vehicle]``
``start`` cell, ``v_max`` and ``v_slow`` (m/s, speeds of the kinematic model), ``yaw`` (rad);
``[controller]`` ``kind`` (a registered law of `laws.py`: ``asr`` or ``pd``), the laws' parameters
(``u_max`` in m/s^2, ``alpha``, ``k`` in 1/s, PD gains: every registered law's keys, `laws.table_ranges`),
``gains`` (a TOML file of these keys, relative to the scenario; the scenario's own keys override it);
``[plant]`` ``fmu`` (relative to the scenario; default: this repo's quadrotor), ``config`` (a named
parameter set of the quadrotor FMU, plant_fmu/configurations.py), ``parameters`` (FMU
parameter overrides), ``[plant.variables]`` (a name map for a foreign FMU: any contract name, the
initial-state parameters x0 ... psi0 included, onto the FMU's own); ``[run]`` ``duration`` (s),
``mode``, ``dt`` (s), ``hold`` (s), ``planner_period_s`` (s).

A scenario has exactly one of ``[route]`` and ``[mission]``; ``[requests]`` and ``[planner]`` go with a
mission. Every request cell is free, used by no other request, and reachable from the start. Loading reads
syntax and ranges and imports no automata library. The world's meaning (cells free, requests apart and
connected to the start, fine regions on free cells and given once) is the `Environment`'s to check, once:
its errors name their subject (`environment.Subject`) and `_world_error` says them of the file's field. A
mission's meaning (the formula parses, names only
propositions some request carries, and some run of the environment satisfies it; the local specification
parses; the caps) is checked once, by `Scenario.compile_mission`, which builds the product the planner
flies with: a run calls it before it makes its run folder.

A route may visit a cell twice only by ending where it started (a closed loop): a cell visited twice in the
middle would make "the route position of z" ambiguous to the controller's progress index and to the
``enter_cell`` events. Limits that the wire protocol imposes (positions, accelerations, the FMU parameter
overrides of a HELLO) are checked here, so that a scenario that loads can be sent.

Limits on input: the file must be a regular file (a symlink is followed and its target checked) of at most
MAX_FILE_BYTES, read with a bounded read; TOML nested too deep for the parser is refused; every number has
the physical range of `RANGES` (unit and bounds beside each key); the mission's formula and local
specification must translate within the caps of `bounded.CAPS` (time, states, memory; each named, with the
environment variable that raises it, in the message).
"""

from __future__ import annotations

import math
import os
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from planner_controller.control.interface import AccelerationLaw
from planner_controller.control.laws import DEFAULT_KIND, Range, kinds, law_class, table_defaults, table_ranges
from planner_controller.control.vector_field import RouteError, exit_facet
from planner_controller.control.vehicle import DEFAULT_PLANNER_PERIOD_S
from planner_controller.planning.environment import (
    BlockedCellError,
    Box,
    Cell,
    Environment,
    FineRegion,
    FineRegionError,
    LocalRequest,
    OutOfBoundsError,
    OverlappingRequestsError,
    Subject,
    UnreachableRequestError,
    WorldError,
    is_request_name,
)
from planner_controller.planning.mission import (
    DEFAULT_PATIENCE,
    CompiledMission,
    MissionSpec,
    compile_mission,
    mission_field,
)
from plant_fmu.configurations import CONFIGURATIONS
from plant_fmu.contract import CONTRACT_NAMES
from protocol.messages import MAX_NAME_LEN, MAX_PARAMS, PARAM_CAP, POS_CAP, TIME_MAX

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_FMU = REPO_ROOT / "build" / "fmu" / "quadrotor.fmu"
MODES = ("lockstep", "realtime")
MAX_GRID_CELLS = 1_000_000  # cells of a grid; the thesis's is 14 x 16 x 8 = 1,792
REFINEMENTS = (2, 3)  # fine cells per coarse cell edge of a fine-resolution region (thesis section 5.3)
DEFAULT_SENSOR_RANGE = 3  # cells, Ulusoy & Belta's example
DEFAULT_CYCLES = 2  # accepting cycles a mission flies (surveillance: two photo -> upload rounds)
DEFAULT_DURATION = 60.0  # s, a run's simulated time limit when [run] sets no duration
MAX_FILE_BYTES = 1 << 20  # bytes of a scenario or gains file (1 MiB: some 60,000 obstacle cells)


# Physical ranges of the scenario's numbers: wide enough for every research value we know of (the thesis,
# our tuner's boxes, racing quadrotors), narrow enough that no value overflows the laws, the bound 2 v_max / k
# or the run's files. Integers are counts. The [controller] keys are the registered laws' (`laws.py`).
RANGES = {
    "environment.cell_size": Range("a length", 0.01, 1000.0, "m"),
    "vehicle.v_max": Range("a speed", 0.001, 50.0, "m/s"),
    "vehicle.v_slow": Range("a speed", 0.001, 50.0, "m/s"),
    "vehicle.yaw": Range("an angle", -math.pi, math.pi, "rad"),
    **{f"controller.{key}": limits for key, limits in table_ranges().items()},
    "run.duration": Range("a duration", 0.0, 86400.0, "s", lo_open=True),
    "run.dt": Range("a tick", 1e-4, 0.1, "s"),
    "run.hold": Range("a duration", 0.0, 3600.0, "s"),
    "run.planner_period_s": Range("a period", 1e-3, 60.0, "s"),
    "requests.local.appear": Range("a time", 0.0, TIME_MAX, "s"),
    "requests.local.priority": Range("an integer", 0, 1_000_000),
    "mission.sensor_range": Range("an integer", 1, 20, "cells"),  # a replan searches (2 range + 1)^3 cells
    "mission.cycles": Range("an integer", 1, 1_000_000),
    "planner.patience": Range("an integer", 1, 1_000_000, "replans"),
}
CONTRACT_VARIABLES = CONTRACT_NAMES  # DESIGN.md "FMU contract": inputs, outputs, initial-state parameters


def _one_line(text: str) -> str:
    return text.replace("\r", "\\r").replace("\n", "\\n")


class ScenarioError(ValueError):
    """A scenario file that cannot be run; the message is one line (line breaks in values are escaped)."""

    def __init__(self, file: Path | str, field_path: str, expected: str, found: str):
        self.file = str(file)
        self.field_path = field_path
        self.expected = expected
        self.found = found
        super().__init__(_one_line(f"{file}: {field_path}: expected {expected}, found {found}"))


@dataclass(frozen=True)
class VehicleSpec:
    start: Cell  # cell indices
    v_max: float  # m/s, normal speed bound of the kinematic model
    v_slow: float  # m/s, speed in fine-resolution regions
    yaw: float  # rad, held yaw command


@dataclass(frozen=True)
class ControllerSpec:
    """The [controller] section: which registered law flies, and the numbers of the table.

    `params` holds every registered law's parameters (the file's value, else the law's default), so a study
    that switches the kind (`changed`) flies the other law with the keys the file gave it.
    """

    kind: str  # a registered law's name (laws.kinds())
    params: Mapping[str, float] = field(default_factory=dict, hash=False)  # units: laws.table_ranges()
    gains_file: Path | None = None  # the included gains file, if any

    def __post_init__(self) -> None:
        law_class(self.kind)  # raises LawError (a ValueError) naming the registered kinds
        defaults = table_defaults()
        unknown = sorted(set(self.params) - set(defaults))
        if unknown:
            raise ValueError(f"controller params must be among {', '.join(defaults)}, got {', '.join(unknown)}")
        object.__setattr__(self, "params", {**defaults, **self.params})

    def law(self, dt: float | None = None) -> AccelerationLaw:
        """A fresh law of this kind with its parameters from `params`; dt (s) is the control tick."""
        return law_class(self.kind).build(self.params, dt)

    def changed(self, kind: str | None = None, **params: float) -> ControllerSpec:
        """This section with another kind and/or some parameters replaced."""
        return replace(self, kind=kind or self.kind, params={**self.params, **params})

    def table(self) -> dict[str, Any]:
        """The [controller] keys that give this section (without its gains file)."""
        return {"kind": self.kind, **self.params}


@dataclass(frozen=True)
class PlantSpec:
    fmu: Path
    parameters: Mapping[str, float] = field(default_factory=dict)  # FMU parameter overrides
    variables: Mapping[str, str] = field(default_factory=dict)  # contract name -> FMU variable name


@dataclass(frozen=True)
class RunSpec:
    duration: float  # s, simulated time limit
    mode: str  # "lockstep" or "realtime"
    dt: float  # s, control tick
    hold: float  # s, how long the goal must hold before a route run completes
    planner_period_s: float = DEFAULT_PLANNER_PERIOD_S  # s, the planner's period, lockstep and realtime alike

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"run mode must be one of {', '.join(MODES)}, got {self.mode!r}")


@dataclass(frozen=True)
class Scenario:
    name: str
    path: Path
    text: str  # the file as read, copied into the run folder
    environment: Environment
    route: tuple[Cell, ...] | None  # a fixed route, or None for a mission
    vehicle: VehicleSpec
    controller: ControllerSpec
    plant: PlantSpec
    run: RunSpec
    mission: MissionSpec | None = None  # the mission, or None for a fixed route
    source: Path | None = None  # the file as it was named (or the API's "<dict>"), for errors found later

    def compile_mission(self) -> CompiledMission | None:
        """The mission's offline part (`mission.compile_mission`), for the run to build once and hand to the
        planner; its meaning is checked here: ScenarioError (one line, naming the field) for a formula that
        does not parse, names no request, has no run in the environment or passes a cap, or a bad local
        specification. None for a fixed route."""
        if self.mission is None:
            return None
        try:
            return compile_mission(self.environment, self.mission, self.vehicle.start)
        except Exception as exc:
            where = mission_field(exc, self.environment)
            if where is None:
                raise
            raise ScenarioError(self.source or self.path, *where, str(exc)) from None


def _describe(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, int | float):
        return f"number {value}"
    if isinstance(value, list):
        return f"array of {len(value)}"
    if isinstance(value, dict):
        return "table"
    return type(value).__name__


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


class _Reader:
    """Reads values out of the parsed TOML of one file, raising ScenarioError with the field path."""

    def __init__(self, file: Path):
        self.file = file

    def error(self, path: str, expected: str, found: str) -> ScenarioError:
        return ScenarioError(self.file, path, expected, found)

    def table(self, data: Any, path: str, allowed: tuple[str, ...] | None) -> dict[str, Any]:
        """A table (absent: empty) whose keys are all in `allowed` (None: any key)."""
        if data is None:
            return {}
        if not isinstance(data, dict):
            raise self.error(path, "a table", _describe(data))
        for key in data:
            if allowed is not None and key not in allowed:
                raise self.error(_join(path, key), f"one of the keys {', '.join(allowed)}", "an unknown key")
        return data

    def number(self, data: dict, key: str, path: str, default: float | None = None, *, lo: float = -math.inf,
               hi: float = math.inf, lo_open: bool = False, what: str = "a number") -> float:
        where = _join(path, key)
        if key not in data:
            if default is None:
                raise self.error(where, what, "nothing (the key is required)")
            return default
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise self.error(where, what, _describe(value))
        if value < lo or value > hi or (lo_open and value == lo):
            raise self.error(where, what, _describe(value))
        return float(value)

    def integer(self, value: Any, path: str, lo: int = 1) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or value < lo:
            raise self.error(path, f"an integer >= {lo}", _describe(value))
        return value

    def counted(self, data: dict, key: str, path: str, default: int) -> int:
        """An integer count in the range RANGES gives for the key."""
        where = _join(path, key)
        value, limits = data.get(key, default), RANGES[f"{path.split('[')[0]}.{key}"]
        if isinstance(value, bool) or not isinstance(value, int) or not limits.lo <= value <= limits.hi:
            raise self.error(where, limits.expected(), _describe(value))
        return value

    def string(self, data: dict, key: str, path: str, default: str | None,
               choices: tuple[str, ...] = ()) -> str:
        where = _join(path, key)
        if key not in data:
            if default is None:
                raise self.error(where, "a string", "nothing (the key is required)")
            return default
        value = data[key]
        expected = f"one of {', '.join(repr(c) for c in choices)}" if choices else "a string"
        if not isinstance(value, str) or (choices and value not in choices):
            raise self.error(where, expected, _describe(value))
        return value

    def boolean(self, data: dict, key: str, path: str, default: bool) -> bool:
        value = data.get(key, default)
        if not isinstance(value, bool):
            raise self.error(_join(path, key), "true or false", _describe(value))
        return value

    def proposition(self, value: Any, path: str) -> str:
        """A request name usable in a formula: [a-z][a-z0-9_]*, not 'true' or 'false'."""
        if not is_request_name(value) or len(value) > MAX_NAME_LEN:
            raise self.error(path, f"a request name matching [a-z][a-z0-9_]* (at most {MAX_NAME_LEN} "
                             "characters, not true or false)", _describe(value))
        return value

    def name(self, value: Any, path: str, what: str) -> str:
        """A printable, non-empty name of at most MAX_NAME_LEN characters (the wire protocol's limit)."""
        if not isinstance(value, str) or not value or not value.isprintable() or len(value) > MAX_NAME_LEN:
            raise self.error(path, f"{what}: a printable string of 1 to {MAX_NAME_LEN} characters",
                             _describe(value))
        return value

    def cell(self, value: Any, path: str) -> Cell:
        if (not isinstance(value, list) or len(value) != 3
                or any(isinstance(v, bool) or not isinstance(v, int) for v in value)):
            raise self.error(path, "a cell [i, j, k] of three integers", _describe(value))
        return (value[0], value[1], value[2])

    def cells(self, data: dict, key: str, path: str) -> list[Cell]:
        value = data.get(key, [])
        if not isinstance(value, list):
            raise self.error(_join(path, key), "an array of cells", _describe(value))
        return [self.cell(v, f"{_join(path, key)}[{i}]") for i, v in enumerate(value)]

    def path(self, data: dict, key: str, path: str, default: Path | None) -> Path | None:
        """A file path, relative to this file's folder unless absolute; not checked for existence."""
        if key not in data:
            return default
        value = data[key]
        if not isinstance(value, str) or not value or "\0" in value:
            raise self.error(_join(path, key), "a file path", _describe(value))
        resolved = Path(value) if Path(value).is_absolute() else (self.file.parent / value)
        try:
            return resolved.resolve()
        except (OSError, RuntimeError) as exc:  # RuntimeError: a symlink loop on Python 3.11
            raise self.error(_join(path, key), "a file path", f"{value!r} ({exc})") from None

    def existing_file(self, file: Path, path: str, what: str) -> None:
        try:
            found = file.is_file()
        except OSError as exc:  # e.g. a name too long for the file system
            raise self.error(path, what, f"{file} ({exc.strerror or exc})") from None
        if not found:
            reason = "not a regular file" if file.exists() else "no such file"
            raise self.error(path, what, f"{file} ({reason})")


def _in_grid(r: _Reader, cell: Cell, shape: tuple[int, ...], path: str) -> None:
    if not all(0 <= cell[a] < shape[a] for a in range(3)):
        raise r.error(path, f"a cell inside the grid {list(shape)}", str(list(cell)))


def _environment(r: _Reader, data: Any) -> Environment:
    env = r.table(data, "environment", ("shape", "cell_size", "obstacles", "obstacle_boxes", "fine_regions"))
    if "shape" not in env:
        raise r.error("environment.shape", "a grid shape [nx, ny, nz]", "nothing (the key is required)")
    shape = env["shape"]
    if not isinstance(shape, list) or len(shape) != 3:
        raise r.error("environment.shape", "a grid shape [nx, ny, nz]", _describe(shape))
    shape = tuple(r.integer(n, f"environment.shape[{i}]") for i, n in enumerate(shape))
    if math.prod(shape) > MAX_GRID_CELLS:
        raise r.error("environment.shape", f"a grid of at most {MAX_GRID_CELLS} cells",
                      f"{list(shape)}, {math.prod(shape)} cells")
    cell_size = r.number(env, "cell_size", "environment", 1.0, **RANGES["environment.cell_size"].bounds())
    if max(shape) * cell_size > POS_CAP:
        raise r.error("environment.cell_size", f"a grid at most {POS_CAP:g} m across (the protocol's cap)",
                      f"{max(shape) * cell_size:g} m")
    obstacles = r.cells(env, "obstacles", "environment")
    for i, c in enumerate(obstacles):
        _in_grid(r, c, shape, f"environment.obstacles[{i}]")
    boxes_raw = env.get("obstacle_boxes", [])
    if not isinstance(boxes_raw, list):
        raise r.error("environment.obstacle_boxes", "an array of {lo, hi} tables", _describe(boxes_raw))
    boxes = []
    for i, b in enumerate(boxes_raw):
        where = f"environment.obstacle_boxes[{i}]"
        b = r.table(b, where, ("lo", "hi"))
        if "lo" not in b or "hi" not in b:
            missing = "lo" if "lo" not in b else "hi"
            raise r.error(where, "a table with lo and hi cells", f"a table without {missing}")
        lo, hi = r.cell(b["lo"], f"{where}.lo"), r.cell(b["hi"], f"{where}.hi")
        _in_grid(r, lo, shape, f"{where}.lo")
        _in_grid(r, hi, shape, f"{where}.hi")
        try:
            boxes.append(Box(lo, hi))
        except WorldError:
            raise r.error(where, "lo <= hi on every axis", f"lo {list(lo)}, hi {list(hi)}") from None
    fields = _Fields(obstacles)
    try:
        base = Environment(shape=shape, cell_size=cell_size, obstacles=frozenset(obstacles),
                           obstacle_boxes=tuple(boxes))
    except WorldError as exc:
        raise _world_error(r, exc, fields, None) from None
    regions = _fine_regions(r, env.get("fine_regions", []), shape)
    if not regions:
        return base
    try:
        return replace(base, fine_regions=regions)
    except WorldError as exc:
        raise _world_error(r, exc, fields, base) from None


def _fine_regions(r: _Reader, data: Any, shape: tuple[int, int, int]) -> tuple[FineRegion, ...]:
    """The [[environment.fine_regions]]: each a coarse cell with obstacles at a finer grid (syntax and ranges;
    that the cell is free and given once is the Environment's to check)."""
    if not isinstance(data, list):
        raise r.error("environment.fine_regions", "an array of {cell, refinement, obstacles} tables",
                      _describe(data))
    regions: list[FineRegion] = []
    for i, raw in enumerate(data):
        where = f"environment.fine_regions[{i}]"
        region = r.table(raw, where, ("cell", "refinement", "obstacles"))
        for key in ("cell", "refinement", "obstacles"):
            if key not in region:
                raise r.error(f"{where}.{key}", "a value", "nothing (the key is required)")
        cell = r.cell(region["cell"], f"{where}.cell")
        _in_grid(r, cell, shape, f"{where}.cell")
        refinement = region["refinement"]
        if isinstance(refinement, bool) or refinement not in REFINEMENTS:
            raise r.error(f"{where}.refinement", "2 or 3", _describe(refinement))
        fine = r.cells(region, "obstacles", where)
        if not fine:
            raise r.error(f"{where}.obstacles", "at least one fine obstacle cell (else the cell is free)",
                          "an empty array")
        for j, f in enumerate(fine):
            if not all(0 <= x < refinement for x in f):
                raise r.error(f"{where}.obstacles[{j}]", f"a fine cell with every index in [0, {refinement})",
                              str(list(f)))
        regions.append(FineRegion(cell, refinement, frozenset(fine)))
    return tuple(regions)


@dataclass
class _Fields:
    """Where in the file each entry of the world came from: names a world error's subject as a field."""

    obstacles: list[Cell]  # environment.obstacles, in file order
    global_cells: dict[str, list[Cell]] = field(default_factory=dict)  # requests.global.<name>, in file order
    local_names: list[str] = field(default_factory=list)  # requests.local[i].name

    def of(self, s: Subject) -> str:
        if s.kind == "obstacle":
            return f"environment.obstacles[{self.obstacles.index(s.cell)}]"
        if s.kind == "obstacle_box":
            return f"environment.obstacle_boxes[{s.key}]"
        if s.kind == "fine_region":
            return f"environment.fine_regions[{s.key}].cell"
        if s.kind == "global":
            where = f"requests.global.{s.key}"
            return where if s.cell is None else f"{where}[{self.global_cells[str(s.key)].index(s.cell)}]"
        if s.kind == "local":
            where = f"requests.local[{self.local_names.index(str(s.key))}]"
            return f"{where}.cell" if s.cell is not None else f"{where}.name"
        return "vehicle.start"


def _world_error(r: _Reader, exc: WorldError, fields: _Fields, env: Environment | None,
                 start: Cell | None = None) -> ScenarioError:
    """A world's own check, said of the file's field: the Environment judges, the file names."""
    s, other = exc.subject, exc.other
    if s is None or s.cell is None:  # an error of no one cell (a name, a request without cells)
        return r.error("environment" if s is None else fields.of(s), "a valid world", str(exc))
    where, cell = fields.of(s), list(s.cell)
    if isinstance(exc, BlockedCellError) and env is not None:
        return r.error(where, "a free cell", f"{cell}, {_blocker(env, s.cell)}")
    if isinstance(exc, OverlappingRequestsError) and other is not None:
        return r.error(where, "a cell no other request uses", f"{cell}, also {fields.of(other)}")
    if isinstance(exc, UnreachableRequestError) and env is not None and start is not None and other is not None:
        cut = s if not env.connected(start, s.cell) else other  # the one of the two that start cannot reach
        return r.error(fields.of(cut), f"a cell reachable from vehicle.start {list(start)}",
                       f"{list(cut.cell)}, which obstacles cut off")
    if isinstance(exc, FineRegionError) and other is not None:
        return r.error(where, "a cell no other fine region uses", f"{cell}, also environment.fine_regions[{other.key}]")
    if isinstance(exc, FineRegionError) and env is not None:
        return r.error(where, "a cell that is not an obstacle", f"{cell}, {_blocker(env, s.cell)}")
    if isinstance(exc, OutOfBoundsError) and env is not None:
        return r.error(where, f"a cell inside the grid {list(env.shape)}", str(cell))
    return r.error(where, "a valid entry of the world", str(exc))


def _blocker(env: Environment, cell: Cell) -> str:
    """Which entry of [environment] blocks a cell, for messages."""
    if cell in env.obstacles:
        return "an obstacle of environment.obstacles"
    for i, box in enumerate(env.obstacle_boxes):
        if all(box.lo[a] <= cell[a] <= box.hi[a] for a in range(3)):
            return f"inside environment.obstacle_boxes[{i}]"
    for i, region in enumerate(env.fine_regions):
        if region.cell == cell:
            return f"the fine-resolution region environment.fine_regions[{i}]"
    return "a blocked cell"


def _route(r: _Reader, data: Any, env: Environment) -> tuple[Cell, ...] | None:
    if data is None:
        return None
    route = r.table(data, "route", ("cells",))
    if "cells" not in route:
        raise r.error("route.cells", "an array of cells", "nothing (the key is required)")
    cells = r.cells(route, "cells", "route")
    if not cells:
        raise r.error("route.cells", "at least one cell", "an empty array")
    first_visit: dict[Cell, int] = {}
    for i, c in enumerate(cells):
        where = f"route.cells[{i}]"
        _in_grid(r, c, env.shape, where)
        if not env.is_free(c):
            raise r.error(where, "a free cell", f"{list(c)}, {_blocker(env, c)}")
        if i:
            try:
                exit_facet(cells[i - 1], c)
            except RouteError:
                raise r.error(where, f"a cell sharing a face with route.cells[{i - 1}] {list(cells[i - 1])}",
                              str(list(c))) from None
        if c in first_visit and not (i == len(cells) - 1 and first_visit[c] == 0):
            raise r.error(where, "a cell not visited before (only the last cell may return to the first)",
                          f"{list(c)}, already route.cells[{first_visit[c]}]")
        first_visit.setdefault(c, i)
    return tuple(cells)


def _requests(r: _Reader, data: Any, env: Environment, start: Cell) -> Environment:
    """The environment with a mission's [requests]: each on a free cell of its own, reachable from start."""
    req = r.table(data, "requests", ("global", "local"))
    fields = _Fields(sorted(env.obstacles))

    def claim(cell: Cell, where: str, listed: list[Cell], name: str) -> None:
        _in_grid(r, cell, env.shape, where)
        if cell in listed:  # the world holds a request's cells as a set: a repeat is the file's to catch
            raise r.error(where, "a cell no other request uses", f"{list(cell)}, also {name}[{listed.index(cell)}]")
        listed.append(cell)

    table = r.table(req.get("global"), "requests.global", None)
    global_requests: dict[str, frozenset[Cell]] = {}
    for name in table:
        where = f"requests.global.{name}"
        r.proposition(name, where)
        cells = r.cells(table, name, "requests.global")
        if not cells:
            raise r.error(where, "at least one cell", "an empty array")
        listed = fields.global_cells.setdefault(name, [])
        for i, cell in enumerate(cells):
            claim(cell, f"{where}[{i}]", listed, where)
        global_requests[name] = frozenset(cells)
    raw = req.get("local", [])
    if not isinstance(raw, list):
        raise r.error("requests.local", "an array of [[requests.local]] tables", _describe(raw))
    local: list[LocalRequest] = []
    for i, item in enumerate(raw):
        where = f"requests.local[{i}]"
        item = r.table(item, where, ("name", "cell", "appear", "disappear", "priority"))
        for key in ("name", "cell"):
            if key not in item:
                raise r.error(f"{where}.{key}", "a value", "nothing (the key is required)")
        name = r.proposition(item["name"], f"{where}.name")
        if name in global_requests:
            raise r.error(f"{where}.name", "a name no global request uses", _describe(name))
        cell = r.cell(item["cell"], f"{where}.cell")
        _in_grid(r, cell, env.shape, f"{where}.cell")
        fields.local_names.append(name)
        appear = r.number(item, "appear", where, 0.0, **RANGES["requests.local.appear"].bounds())
        disappear = None
        if "disappear" in item:
            disappear = r.number(item, "disappear", where, lo=appear, lo_open=True, hi=TIME_MAX,
                                 what=f"a time after {where}.appear ({appear:g} s)")
        priority = r.counted(item, "priority", where, 0)
        local.append(LocalRequest(name, cell, appear, disappear, priority))
    try:  # each request on a free cell of its own, all connected to one another and to the start
        world = replace(env, global_requests=global_requests, local_requests=tuple(local))
        world.check_start(start)
    except WorldError as exc:
        raise _world_error(r, exc, fields, env, start) from None
    return world


def _mission(r: _Reader, data: Any, planner: Any) -> MissionSpec:
    """[mission] and [planner]: their syntax and ranges. Their meaning (the formula against the requests,
    the caps) is `Scenario.compile_mission`'s, done once, where the run builds the product."""
    m = r.table(data, "mission", ("formula", "local", "sensor_range", "cycles"))
    formula = r.string(m, "formula", "mission", None)
    if not formula.strip():
        raise r.error("mission.formula", "an LTL formula", "an empty string")
    local = r.string(m, "local", "mission", None) if "local" in m else None
    p = r.table(planner, "planner", ("fallback", "fine_resolution", "patience"))
    mission = MissionSpec(
        formula=formula,
        local=local,
        sensor_range=r.counted(m, "sensor_range", "mission", DEFAULT_SENSOR_RANGE),
        cycles=r.counted(m, "cycles", "mission", DEFAULT_CYCLES),
        fallback=r.boolean(p, "fallback", "planner", True),
        fine_resolution=r.boolean(p, "fine_resolution", "planner", True),
        patience=r.counted(p, "patience", "planner", DEFAULT_PATIENCE),
    )
    return mission


def _vehicle(r: _Reader, data: Any, env: Environment, route: tuple[Cell, ...] | None) -> VehicleSpec:
    v = r.table(data, "vehicle", ("start", "v_max", "v_slow", "yaw"))
    if "start" in v:
        start = r.cell(v["start"], "vehicle.start")
    elif route:
        start = route[0]
    else:
        raise r.error("vehicle.start", "a start cell (or a [route])", "nothing")
    _in_grid(r, start, env.shape, "vehicle.start")
    try:
        env.check_start(start)  # free (env has no requests yet: their reach is `_requests`'s check)
    except WorldError as exc:
        raise _world_error(r, exc, _Fields([]), env) from None
    if route and start != route[0]:
        raise r.error("vehicle.start", f"the first route cell {list(route[0])}", str(list(start)))
    v_max = r.number(v, "v_max", "vehicle", 0.6, **RANGES["vehicle.v_max"].bounds())
    v_slow = r.number(v, "v_slow", "vehicle", min(0.3, v_max), **RANGES["vehicle.v_slow"].bounds())
    if v_slow > v_max:
        raise r.error("vehicle.v_slow", f"a speed <= vehicle.v_max ({v_max} m/s)", _describe(v_slow))
    yaw = r.number(v, "yaw", "vehicle", 0.0, **RANGES["vehicle.yaw"].bounds())
    return VehicleSpec(start=start, v_max=v_max, v_slow=v_slow, yaw=yaw)


def controller_keys() -> tuple[str, ...]:
    """The keys of a [controller] table: the kind, every registered law's parameters, the gains file."""
    return ("kind", *table_ranges(), "gains")


def _controller_values(r: _Reader, c: dict[str, Any], path: str) -> dict[str, Any]:
    """The validated values of the controller keys present in `c` (of one file)."""
    values: dict[str, Any] = {}
    if "kind" in c:
        values["kind"] = r.string(c, "kind", path, None, kinds())
    for key, limits in table_ranges().items():
        if key in c:
            values[key] = r.number(c, key, path, **limits.bounds())
    return values


def _controller(r: _Reader, data: Any) -> ControllerSpec:
    c = r.table(data, "controller", controller_keys())
    gains_file = r.path(c, "gains", "controller", None)
    values = {"kind": DEFAULT_KIND}
    if gains_file is not None:
        r.existing_file(gains_file, "controller.gains", "an existing gains file")
        values.update(_gains_values(gains_file))
    values.update(_controller_values(r, c, "controller"))  # the scenario's own keys win
    kind = values.pop("kind")
    return ControllerSpec(kind, values, gains_file=gains_file)


def load_gains(path: str | Path) -> ControllerSpec:
    """A gains file (as written by `tune`) as a scenario's `[controller] gains = "..."` reads it: its keys
    over the defaults. Raises ScenarioError (one line, naming the file and field)."""
    path = Path(path).resolve()
    return _controller(_Reader(path), {"gains": str(path)})


def _gains_values(path: Path) -> dict[str, Any]:
    """A gains file (as written by `tune`): a [controller] table, or bare keys, of the controller keys."""
    data = _parse(path)[1]
    g = _Reader(path)
    prefix = "controller" if "controller" in data else ""
    if prefix:
        g.table(data, "", ("controller",))
    table = g.table(data.get("controller", data), prefix, tuple(k for k in controller_keys() if k != "gains"))
    return _controller_values(g, table, prefix)


def _plant(r: _Reader, data: Any) -> PlantSpec:
    p = r.table(data, "plant", ("fmu", "config", "parameters", "variables"))
    fmu = r.path(p, "fmu", "plant", DEFAULT_FMU)
    if fmu != DEFAULT_FMU:  # the default FMU is built on demand by the runtime
        r.existing_file(fmu, "plant.fmu", "an existing FMU file")
    params = r.table(p.get("parameters"), "plant.parameters", None)
    parameters: dict[str, float] = {}
    if "config" in p:  # a named parameter set; the file's own parameters win
        parameters.update(CONFIGURATIONS[r.string(p, "config", "plant", None, tuple(CONFIGURATIONS))])
    if len(parameters.keys() | params.keys()) > MAX_PARAMS:
        raise r.error("plant.parameters", f"at most {MAX_PARAMS} parameter overrides (with plant.config's)",
                      f"{len(parameters.keys() | params.keys())}")
    for name in params:
        r.name(name, f"plant.parameters.{name}", "a parameter name")
        parameters[name] = r.number(params, name, "plant.parameters", lo=-PARAM_CAP, hi=PARAM_CAP,
                                    what=f"a number in [-{PARAM_CAP:g}, {PARAM_CAP:g}]")
    names = r.table(p.get("variables"), "plant.variables", CONTRACT_VARIABLES)
    variables: dict[str, str] = {}
    for key, value in names.items():
        taken = [other for other, name in variables.items() if name == value]
        if taken:
            raise r.error(f"plant.variables.{key}", "a one-to-one map (each FMU variable for one contract name)",
                          f"{value!r}, which {taken[0]} maps to too")
        variables[key] = r.name(value, f"plant.variables.{key}", "an FMU variable name")
    return PlantSpec(fmu=fmu, parameters=parameters, variables=variables)


def _run(r: _Reader, data: Any) -> RunSpec:
    run = r.table(data, "run", ("duration", "mode", "dt", "hold", "planner_period_s"))
    return RunSpec(
        duration=r.number(run, "duration", "run", DEFAULT_DURATION, **RANGES["run.duration"].bounds()),
        mode=r.string(run, "mode", "run", "lockstep", MODES),
        dt=r.number(run, "dt", "run", 0.005, **RANGES["run.dt"].bounds()),
        hold=r.number(run, "hold", "run", 1.0, **RANGES["run.hold"].bounds()),
        planner_period_s=r.number(run, "planner_period_s", "run", DEFAULT_PLANNER_PERIOD_S,
                                  **RANGES["run.planner_period_s"].bounds()),
    )


def _kind(mode: int) -> str:
    """What a file that is not a regular file is, for messages."""
    kinds = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
             (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
    return next((name for test, name in kinds if test(mode)), "not a regular file")


def _read_bounded(path: Path) -> bytes:
    """The bytes of a regular file of at most MAX_FILE_BYTES. A FIFO or a device is refused before it is
    opened (opening a FIFO blocks), and again on the open descriptor, which is what is read."""
    expected = f"a regular file of at most {MAX_FILE_BYTES} bytes"
    try:
        found = path.stat()  # follows symlinks: the target is what is checked
        if not stat.S_ISREG(found.st_mode):
            target = path.resolve()
            raise ScenarioError(path, "(file)", expected, _kind(found.st_mode)
                                + (f" ({target})" if target != path.absolute() else ""))
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as f:
            mode = os.fstat(f.fileno()).st_mode
            if not stat.S_ISREG(mode):
                raise ScenarioError(path, "(file)", expected, _kind(mode))
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ScenarioError(path, "(file)", "a readable TOML file", exc.strerror or str(exc)) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ScenarioError(path, "(file)", expected, f"more than {MAX_FILE_BYTES} bytes")
    return raw


def _parse(path: Path) -> tuple[str, dict[str, Any]]:
    """The text of a TOML file and its parsed content."""
    return parse_bytes(path, _read_bounded(path))


def parse_bytes(path: Path, raw: bytes) -> tuple[str, dict[str, Any]]:
    """The text and parsed content of TOML bytes: a file's, or a scenario dict's written out (`path` names
    them in errors)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        found = f"byte {raw[exc.start]:#04x} at offset {exc.start}"
        raise ScenarioError(path, "(file)", "UTF-8 text", found) from None
    try:
        return text, tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(path, "(syntax)", "valid TOML", str(exc)) from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ScenarioError(path, "(syntax)", "TOML arrays and inline tables nested a few hundred deep at most",
                            "deeper nesting") from None


TOP_LEVEL = ("name", "description", "environment", "requests", "route", "mission", "planner", "vehicle",
             "controller", "plant", "run")


def load(path: str | Path) -> Scenario:
    """Read and validate a scenario file; raises ScenarioError (one line) for anything wrong in it."""
    path = Path(path)
    return from_data(path, *_parse(path))


def from_data(path: Path, text: str, data: dict[str, Any]) -> Scenario:
    """Validate the parsed TOML `data` of a scenario as `load` does a file's. `path` names it in errors and
    anchors its relative paths (its folder); `text` is the TOML copied into the run folder."""
    r = _Reader(path)
    r.table(data, "", TOP_LEVEL)
    name = r.name(data.get("name", path.stem), "name", "the scenario's name (it names the run folder)")
    r.string(data, "description", "", "")
    if "environment" not in data:
        raise r.error("environment", "an [environment] section", "nothing (the section is required)")
    environment = _environment(r, data["environment"])
    route = _route(r, data.get("route"), environment)
    if route is None and "mission" not in data:
        raise r.error("route", "a [route] section or a [mission] section", "nothing")
    if route is not None:
        if "mission" in data:
            raise r.error("mission", "either a [route] or a [mission] section", "both")
        for section in ("requests", "planner"):
            if section in data:
                raise r.error(section, "a [mission] section to go with it", "a fixed-route scenario")
    vehicle = _vehicle(r, data.get("vehicle"), environment, route)
    mission = None
    if route is None:
        environment = _requests(r, data.get("requests"), environment, vehicle.start)
        mission = _mission(r, data["mission"], data.get("planner"))
    return Scenario(
        name=name,
        path=path.resolve(),
        text=text,
        environment=environment,
        route=route,
        vehicle=vehicle,
        controller=_controller(r, data.get("controller")),
        plant=_plant(r, data.get("plant")),
        run=_run(r, data.get("run")),
        mission=mission,
        source=path,
    )
