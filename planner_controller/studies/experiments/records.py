"""The typed records of results.json, and the codec between them and its JSON.

Every experiment module's `collect` returns frozen dataclasses built from these; results.json is written from
them (`to_json`, with SCHEMA_VERSION) and read back into them (`from_json`, which checks the version and every
field's type), so report.md and the figures are rendered from the records alone. The layout of results.json
is the records' fields, in order, with tuples as lists.

A table row keeps its run's metrics.json values (`Row.values`) under the metric names the table shows: the
keys are those of metrics.json (a dotted key for a nested table, "interface.k"), not fields of ours.
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any, TypeVar

from planner_controller.control.laws import law_class
from planner_controller.control.vector_field import DEFAULT_GAINS
from planner_controller.studies import report
from planner_controller.studies.batch import Outcome

SCHEMA_VERSION = 1  # results.json's "schema_version"; a change of the records' fields raises it

class ResultsError(ValueError):
    """results.json does not hold the records of this version (one line, with the field path)."""


# ---- the codec --------------------------------------------------------------------------------------------


def to_json(value: Any) -> Any:
    """A record (or a tuple, list, mapping or plain value of them) as JSON data; a field that defaults to
    None is left out while it is None (`from_json` gives it back)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        custom = getattr(value, "to_json", None)
        if custom is not None:
            return custom()
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)
                if not (f.default is None and getattr(value, f.name) is None)}
    if isinstance(value, tuple | list):
        return [to_json(x) for x in value]
    if isinstance(value, Mapping):
        return {str(k): to_json(v) for k, v in value.items()}
    return value


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_json(cls: Any, data: Any, path: str = "results") -> Any:
    """`data` (JSON) read back as `cls`, a record type or a type hint of the records' fields."""
    origin, args = typing.get_origin(cls), typing.get_args(cls)
    if cls is Any:
        return data
    if origin in (types.UnionType, typing.Union):
        if data is None and type(None) in args:
            return None
        (inner,) = [a for a in args if a is not type(None)]
        return from_json(inner, data, path)
    if dataclasses.is_dataclass(cls):
        custom = getattr(cls, "from_json", None)
        if custom is not None:
            return custom(data, path)
        if not isinstance(data, dict):
            raise ResultsError(f"{path}: expected a table of {cls.__name__}, found {type(data).__name__}")
        hints, fields = _hints(cls), [f for f in dataclasses.fields(cls) if f.init]
        missing = [f.name for f in fields if f.name not in data
                   and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ResultsError(f"{path}: {cls.__name__} needs {', '.join(missing)}, found none")
        values = {f.name: from_json(hints[f.name], data[f.name], f"{path}.{f.name}") for f in fields if f.name in data}
        try:
            return cls(**values)
        except ValueError as exc:  # a record's own check (ExperimentConfig's grid ascends, ...)
            raise ResultsError(f"{path}: {exc}") from None
    if origin is tuple:
        _list(data, path)
        return tuple(from_json(args[0], x, f"{path}[{i}]") for i, x in enumerate(data))
    if origin in (dict, Mapping):
        if not isinstance(data, dict):
            raise ResultsError(f"{path}: expected a table, found {type(data).__name__}")
        return {k: from_json(args[1], v, f"{path}.{k}") for k, v in data.items()}
    if cls is float:
        if isinstance(data, bool) or not isinstance(data, int | float):
            raise ResultsError(f"{path}: expected a number, found {data!r}")
        return data
    if cls in (int, bool, str):
        if not isinstance(data, cls) or (cls is int and isinstance(data, bool)):
            raise ResultsError(f"{path}: expected {cls.__name__}, found {data!r}")
        return data
    raise TypeError(f"{path}: no JSON form for {cls!r}")  # a record field of a type the codec lacks: our bug


def _list(data: Any, path: str) -> None:
    if not isinstance(data, list):
        raise ResultsError(f"{path}: expected a list, found {type(data).__name__}")


# ---- what several experiments share ----------------------------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Row:
    """A run in a table: its metrics.json values under the table's keys, its link, or why it has none.

    `run` links it when a table of report.md shows it; `folder` when it is only listed (no table line)."""

    name: str  # the run's name
    values: Mapping[str, Any]  # metric name -> its value in the run's metrics.json
    run: str | None = None  # metrics.json relative to the experiments folder, for a table row
    folder: str | None = None  # the same, for a run that no table shows
    error: str | None = None  # one line, when the run failed

    @property
    def link(self) -> str | None:
        return self.run or self.folder


@dataclass(frozen=True, kw_only=True)
class SweepRow(Row):
    """A run of a v_max sweep."""

    safe: bool  # completed, and never outside the assigned cells


@dataclass(frozen=True, kw_only=True)
class RouteRow(Row):
    """A run on one of several routes."""

    route: str  # the route file's stem


@dataclass(frozen=True)
class Steady:
    """The steady error after turns of a run (`report.steady_error`) and the ASR's predicted lag there."""

    median_m: float | None  # m, None when no tick counts as steady
    ticks: int  # ticks it is taken over
    windows: int  # stretches between turns with such ticks
    median_speed: float | None  # m/s, of z over those ticks
    settle_s: float  # s after a turn before the error counts
    moving_speed: float  # m/s, below it z hovers
    predicted_lag_m: float | None  # m, 2 alpha |v| / (k (1 + alpha)) for the ASR, else None


@dataclass(frozen=True)
class Sweep:
    """A sweep's answer: the highest safe speed (`report.max_safe_speed`), its run and the next step's."""

    max_safe_v_max: float | None  # m/s, None when the lowest speed was unsafe
    boundary: Row | None  # the run at max_safe_v_max
    next: Row | None  # the run one grid step above, None at the end of the grid
    end_of_grid: bool  # safe up to the grid's last speed
    runs: tuple[SweepRow, ...]  # every run, ascending speed


@dataclass(frozen=True)
class Figure:
    """A figure of the report."""

    file: str  # the PNG, relative to the experiments folder
    caption: str


def excursion(outcome: Outcome) -> float | None:
    """The run's largest distance outside its assigned cells (m), from its metrics.json."""
    if outcome.folder is None:
        return None
    return json.loads((outcome.folder / "metrics.json").read_text()).get("max_excursion_m")


def tolerably_safe(outcome: Outcome, tolerance: float = report.TOLERANCE_M) -> bool:
    """Completed, and never more than `tolerance` (m) outside the assigned cells (the 5 cm criterion)."""
    gap = excursion(outcome)
    return outcome.completed and gap is not None and gap <= tolerance


def highest(outcomes: Sequence[Outcome], safe: Sequence[bool]) -> float | None:
    """The highest safe speed of an ascending sweep's outcomes under the criterion `safe` gives."""
    return report.max_safe_speed([o.job.v_max for o in outcomes], safe)


def row(folder: Path, outcome: Outcome, keys: Iterable[str], listed: bool = False, cls: type[Row] = Row,
        **extra: Any) -> Any:
    """A `cls` row of `outcome` in a table (or, `listed`, a row that no table shows), with `extra` fields."""
    if outcome.folder is None:
        return cls(name=outcome.job.name, values={}, error=outcome.error, **extra)
    run = report.RunFolder(outcome.folder, folder)
    link = {"folder" if listed else "run": run.link}
    return cls(name=outcome.job.name, values={key: run.metric(key) for key in keys}, **link, **extra)


def sweep(folder: Path, outcomes: list[Outcome], keys: Iterable[str], shown: bool) -> dict[str, Any]:
    """The fields of a `Sweep` over `outcomes` (ascending speed); its runs as table rows if `shown`."""
    speeds = [o.job.v_max for o in outcomes]
    runs = tuple(row(folder, o, report.E1_RUN_KEYS, not shown, SweepRow, safe=o.safe) for o in outcomes)
    best = report.max_safe_speed(speeds, [o.safe for o in outcomes])
    at = speeds.index(best) if best is not None else -1
    following = outcomes[at + 1] if at + 1 < len(outcomes) else None
    return {"max_safe_v_max": best, "boundary": row(folder, outcomes[at], keys) if best is not None else None,
            "next": row(folder, following, report.NEXT_KEYS) if following else None,
            "end_of_grid": following is None and best is not None, "runs": runs}


def steady(run: report.RunFolder) -> Steady:
    """The steady error after turns of a run (`report.steady_error`), with its law's predicted steady lag
    (`Law.steady_lag`: the ASR's; None for a law without one)."""
    v_max = run.metric("v_max")
    found = report.steady_error(run.trace(), report.MOVING_FRACTION * DEFAULT_GAINS.exit_ratio * v_max)
    lag = None
    if found["median_speed"] is not None:
        law = law_class(run.metric("controller")).build(run.metric("interface"))
        lag = law.steady_lag(found["median_speed"])
    return Steady(**found, predicted_lag_m=lag)


@dataclass(frozen=True)
class Mission:
    """A mission flown as its scenario says (E4, E5), or why it was not."""

    scenario: str  # relative to the repository
    skipped: str | None  # why it was not flown (`plan.optional_scenario`)
    row: Row | None = None
    events: str | None = None  # its events.jsonl, relative to the experiments folder
    local_requests_served: tuple[Mapping[str, Any], ...] | None = None  # metrics.json's, in order
    visits: tuple[tuple[str, ...], ...] | None = None  # the request labels of each visit, in order
    mode_switches: tuple[Mapping[str, Any], ...] = ()  # the planner's mode_switch events
    steady: Steady | None = None

    @property
    def flown(self) -> bool:
        return self.row is not None and self.row.run is not None


def mission(cls: type[M], folder: Path, scenario: str, skipped: str | None, outcomes: list[Outcome]) -> M:
    """The `cls` record of a mission study's one run."""
    if skipped is not None:
        return cls(scenario, skipped)
    (o,) = outcomes
    found = row(folder, o, report.MISSION_KEYS)
    if o.folder is None:
        return cls(scenario, None, found)
    run = report.RunFolder(o.folder, folder)
    served, visits = run.metric("local_requests_served"), run.metric("visits")
    return cls(scenario, None, found, report.relative(o.folder / "events.jsonl", folder),
                   None if served is None else tuple(served),
                   None if visits is None else tuple(tuple(v) for v in visits),
                   tuple(e for e in run.events() if e["event"] == "mode_switch"), steady(run))


M = TypeVar("M", bound=Mission)


def skipped_text(md: report.Markdown, entry: Mission) -> bool:
    """Says why a mission has no numbers (not run, or its run failed); False when it has them."""
    if entry.skipped:
        md.add(f"Not run: {entry.skipped}.", "")
        return True
    if entry.row is None or entry.row.run is None:
        md.add(f"The run failed: {entry.row.error if entry.row else 'no run'}", "")
        return True
    return False
