"""The `sweep` command: one scenario flown over the product of overrides, on the engine, and resumable.

`--set KEY=VALUES` overrides a key of the scenario file (`vehicle.v_max`, `controller.kind`, `plant.fmu`,
`plant.parameters.mass`, `requests.local[0].priority`, ...). VALUES is a range `a:b:step` (inclusive: the
values a + n step for n = 0, 1, ... while they do not pass b, each rounded to the decimals written, never
accumulated), or a comma-separated list of TOML values (`asr,pd`, `0.5,1,2`, `true`, `[1, 2, 3]`); a word
that is not TOML is a string. The grid is the product of the settings, the first one varying slowest. Each
point is the file's parsed TOML with its overrides put in, read by the scenario reader (`scenario.from_data`)
like the file itself: a bad key or value is one line and exit code 2 before anything flies. Path values
(`plant.fmu`, `controller.gains`) are taken relative to the working directory. Every run is a lockstep run,
with the FMU stepped in the worker's process (`--link inproc`, the default) or in a plant process per FMU and
worker over UDP (`--link udp`); both fly the same runs.

A run is keyed by what makes it the same run (`Point.key`: the scenario data with its overrides, and the
digests of the files it reads); its record is written to `parts/<key>.json` as soon as it finishes, so a
rerun into the same `--out` flies only what is missing, and a sweep stopped by Ctrl-C is completed by
running the same command again. `--until-unsafe KEY` flies each series of KEY's values (one per combination
of the other settings) in order and stops it at its first unsafe run (not completed, or the vehicle left its
assigned cells): the higher values of that series are cancelled.

The sweep folder (`--out`, by default `runs/sweep-<scenario>-<digest of the grid>`, so the same command
resumes the same sweep): `runs/` (the run folders), `parts/`, `sweep.json` (the command and the grid),
`results.parquet` and `results.csv` (one row per run: its overrides, its metrics.json flattened, its run
folder) and `summary.png` (the largest tracking error and completion against the first swept key, one line
per value of the second).
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import hashlib
import itertools
import json
import math
import os
import re
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path
from typing import Any, TextIO

from distributed import Future, wait

from planner_controller.control.vector_field import DEFAULT_GAINS
from planner_controller.exits import EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INTERRUPTED, EXIT_OK, ExitStatus
from planner_controller.flight.figure_style import file_figure, tight
from planner_controller.flight.runlog import dump_json
from planner_controller.scenario import REPO_ROOT, Scenario, ScenarioError, _parse, from_data
from planner_controller.studies import bars
from planner_controller.studies.engine import BATCH_LINK, LINKS, LOCKSTEP, Engine, EngineError, EngineInputError, fly

MAX_POINTS = 10_000  # grid points of one sweep (each is a scenario read and kept before anything flies)
PATH_KEYS = ("plant.fmu", "controller.gains")  # the keys the scenario reader reads as file paths
RETRY = {ExitStatus.PLANT_LOST.value, ExitStatus.PLANT_ERROR.value, ExitStatus.INTERRUPTED.value,
         ExitStatus.INTERNAL_ERROR.value, "error"}  # a record with such a status is flown again by a rerun
PLANT_FAULTS = (ExitStatus.PLANT_LOST.value, ExitStatus.PLANT_ERROR.value)
PLANT_RETRIES = 1  # a run whose plant was lost (a plant starved of CPU for a second) is flown again this often
WAIT_S = 0.5  # s between redraws of the progress bar while runs are flying
SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_-]*)(?:\[(\d+)\])?$")


class SweepError(RuntimeError):
    """The sweep could not go on (a worker lost for good); one line."""


class SweepInputError(SweepError, ValueError):
    """A bad setting or option; one line naming it, what was expected and what was found."""


# ---- the settings ------------------------------------------------------------------------------------------


def _decimals(text: str) -> int:
    exponent = Decimal(text).as_tuple().exponent
    return -exponent if isinstance(exponent, int) and exponent < 0 else 0


def _number(text: str) -> float | None:
    try:
        value = Decimal(text.strip())
    except InvalidOperation:
        return None
    return float(value) if value.is_finite() else None


def value_range(option: str, a: str, b: str, step: str) -> list[float | int]:
    """The values a + n step (n = 0, 1, ...) up to b inclusive, rounded to the decimals written."""
    lo, hi, dv = (_number(x) for x in (a, b, step))
    if not dv > 0.0 or hi < lo:
        raise SweepInputError(f"{option}: expected a range a:b:step with step > 0 and b >= a, "
                              f"found {a}:{b}:{step}")
    digits = max(_decimals(x.strip()) for x in (a, b, step))
    span = (hi - lo) / dv + 1e-9  # steps from a to b; the slack keeps b itself when it is a + n step
    if not span < MAX_POINTS:
        raise SweepInputError(f"{option}: expected at most {MAX_POINTS} values, found a range of {span:.3g}")
    count = math.floor(span) + 1
    values = [round(lo + n * dv, digits) for n in range(count)]
    return [int(v) for v in values] if digits == 0 and all(float(x).is_integer() for x in (lo, dv)) else values


def _split(text: str) -> list[str]:
    """`text` split at the commas outside brackets, braces and quotes."""
    parts, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [*parts, text[start:]]


def scalar(text: str) -> Any:
    """A TOML value (number, boolean, string in quotes, array, inline table), else the text as a string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:  # tomllib parses nested arrays recursively
        raise SweepInputError(f"--set: expected TOML values nested a few hundred deep at most, found "
                              f"{text[:40]!r}... nested deeper") from None


@dataclass(frozen=True)
class Setting:
    """One `--set KEY=VALUES`."""

    key: str  # dotted scenario key, e.g. "vehicle.v_max"
    values: tuple[Any, ...]
    text: str  # as given

    @property
    def option(self) -> str:
        return f"--set {self.text}"


def parse_setting(text: str) -> Setting:
    """`KEY=VALUES` (module docstring); raises SweepInputError."""
    key, sep, raw = text.partition("=")
    key, raw = key.strip(), raw.strip()
    option = f"--set {text}"
    if not sep or not key or not raw:
        raise SweepInputError(f"{option}: expected KEY=VALUES (e.g. vehicle.v_max=0.2:3.0:0.1), found {text!r}")
    for segment in key.split("."):
        if not SEGMENT.match(segment):
            raise SweepInputError(f"{option}: expected a dotted scenario key (e.g. vehicle.v_max), found {key!r}")
    bounds = raw.split(":")
    if len(bounds) == 3 and all(_number(x) is not None for x in bounds):
        values: list[Any] = value_range(option, *bounds)
    else:
        words = [w.strip() for w in _split(raw)]
        if any(not w for w in words):
            raise SweepInputError(f"{option}: expected comma-separated values, found an empty one in {raw!r}")
        values = [scalar(w) for w in words]
    if key in PATH_KEYS:
        values = [str(Path(v).resolve()) if isinstance(v, str) else v for v in values]
    if key == "run.mode" and any(v != LOCKSTEP for v in values):
        raise SweepInputError(f"{option}: expected lockstep (a sweep flies lockstep runs), found {raw!r}")
    return Setting(key, tuple(values), text)


def apply(data: dict[str, Any], key: str, value: Any) -> None:
    """Set the dotted `key` of parsed TOML `data` to `value`, making the tables on the way (ValueError)."""
    *tables, last = key.split(".")
    node: Any = data
    for segment in tables:
        name, index = SEGMENT.match(segment).groups()
        if not isinstance(node, dict):
            raise ValueError(f"expected a table above {segment!r}, found {type(node).__name__}")
        node = node.setdefault(name, {}) if index is None else _item(node.get(name), int(index), segment)
    if not isinstance(node, dict):
        raise ValueError(f"expected a table above {last!r}, found {type(node).__name__}")
    name, index = SEGMENT.match(last).groups()
    if index is None:
        node[name] = value
    else:
        _item(node.get(name), int(index), last)
        node[name][int(index)] = value


def _item(array: Any, index: int, segment: str) -> Any:
    if not isinstance(array, list) or index >= len(array):
        found = f"an array of {len(array)}" if isinstance(array, list) else "no array"
        raise ValueError(f"expected an array with an item {index} at {segment!r}, found {found}")
    return array[index]


# ---- the grid ----------------------------------------------------------------------------------------------


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes ("" when it cannot be read: the scenario reader has refused it already)."""
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return ""


@dataclass(frozen=True)
class Point:
    """One run of the grid."""

    index: int  # position in the grid
    overrides: tuple[tuple[str, Any], ...]  # (key, value) per setting
    data: dict[str, Any]  # the scenario's TOML data with the overrides
    text: str  # the file's text with the overrides as comments (the run folder's scenario.toml)
    name: str  # the run's name (its folder is runs/<name>-<UTC stamp>)
    key: str  # what makes two points the same run
    cost: float  # s, expected simulated time (long runs start first)
    series: tuple[tuple[str, Any], ...] = ()  # --until-unsafe: the other settings' values
    step: int = 0  # --until-unsafe: position in its series


def expected_time(s: Scenario) -> float:
    """Expected simulated time (s): a route's flight at v_max (as the experiments estimate it), capped by
    the time limit; a mission's time limit."""
    if s.route is None:
        return s.run.duration
    return min(s.run.duration, len(s.route) * s.environment.cell_size / (DEFAULT_GAINS.exit_ratio * s.vehicle.v_max))


def point_key(data: Mapping[str, Any], s: Scenario) -> str:
    """A run's identity: its scenario data (without the name) and the content of the files it reads."""
    files = {"fmu": file_digest(s.plant.fmu), "gains": file_digest(s.controller.gains_file)
             if s.controller.gains_file else ""}
    body = {"scenario": {k: v for k, v in data.items() if k != "name"}, "files": files}
    return hashlib.sha256(json.dumps(body, sort_keys=True, default=str).encode()).hexdigest()[:20]


def _label(key: str, value: Any) -> str:
    """A setting in a run's name: the key's last part and the value (a file's stem, an array's length)."""
    if key in PATH_KEYS and isinstance(value, str):
        value = Path(value).stem
    elif isinstance(value, list | dict):
        value = len(value)
    return f"{key.rsplit('.', 1)[-1]}{value}"


def grid(path: Path, settings: Sequence[Setting], until: str | None = None) -> list[Point]:
    """Every point of the product of `settings`, each read by the scenario reader (SweepInputError or
    ScenarioError, one line, for a bad key or value)."""
    text, base = _parse(path)
    keys = [s.key for s in settings]
    if len(set(keys)) != len(keys):
        raise SweepInputError(f"--set: expected each key once, found {sorted({k for k in keys if keys.count(k) > 1})}")
    if until is not None and until not in keys:
        raise SweepInputError(f"--until-unsafe: expected one of the --set keys ({', '.join(keys)}), found {until!r}")
    size = math.prod(len(s.values) for s in settings)
    if size > MAX_POINTS:
        raise SweepInputError(f"--set: expected a grid of at most {MAX_POINTS} runs, found {size}")

    def scenario(overrides: Iterable[tuple[Setting, Any]], meaning: bool = False) -> tuple[dict[str, Any], Scenario]:
        """A point's scenario; `meaning`: its mission checked too (`Scenario.compile_mission`)."""
        data = copy.deepcopy(base)
        data.setdefault("run", {})
        if isinstance(data["run"], dict):
            data["run"]["mode"] = LOCKSTEP
        for setting, value in overrides:
            try:
                apply(data, setting.key, value)
            except ValueError as exc:
                raise SweepInputError(f"{path}: {setting.option}: {exc}") from None
        try:
            found = from_data(path, text, data)
            if meaning:
                found.compile_mission()
            return data, found
        except ScenarioError as exc:
            given = ", ".join(f"{s.key}={json.dumps(v)}" for s, v in overrides)
            raise ScenarioError(exc.file, exc.field_path, exc.expected, f"{exc.found} (with {given})") from None

    for setting in settings:  # each value alone first: the error names the one --set that is wrong
        for value in setting.values:
            scenario([(setting, value)], meaning=True)
    points = []
    for index, picks in enumerate(itertools.product(*(range(len(s.values)) for s in settings))):
        pairs = [(setting, setting.values[i]) for setting, i in zip(settings, picks, strict=True)]
        data, s = scenario(pairs)
        overrides = tuple((st.key, v) for st, v in pairs)
        note = "\n# sweep: this run overrides the file above with\n" + "".join(
            f"#   {key} = {json.dumps(value)}\n" for key, value in overrides)
        name = "-".join([s.name, *(_label(k, v) for k, v in overrides)])[:120]
        series = tuple((k, v) for k, v in overrides if k != until) if until else ()
        step = picks[keys.index(until)] if until else 0
        points.append(Point(index, overrides, data, text + note, name, point_key(data, s), expected_time(s),
                            series, step))
    return points


def default_out(path: Path, settings: Sequence[Setting], until: str | None) -> Path:
    """runs/sweep-<scenario>-<digest of the file and the settings>: the same command, the same folder."""
    body = json.dumps({"scenario": str(path.resolve()), "set": [[s.key, list(s.values)] for s in settings],
                       "until": until}, default=str)
    return REPO_ROOT / "runs" / f"sweep-{path.stem}-{hashlib.sha256(body.encode()).hexdigest()[:10]}"


# ---- one run, on a worker ----------------------------------------------------------------------------------


def fly_point(path: Path, text: str, data: dict[str, Any], name: str, out: Path, figures: bool,
              link: str = BATCH_LINK) -> dict[str, Any]:
    """The engine's task: fly one grid point on this worker over `link`; returns its record (without key)."""
    try:
        s = dataclasses.replace(from_data(path, text, data), name=name)
        result = fly(s, out, s.plant.fmu, figures, link)
    except Exception as exc:  # one broken run must not end a sweep of hundreds: its row shows the message
        return {"status": "error", "fault": f"{type(exc).__name__}: {exc}".splitlines()[0], "folder": None,
                "metrics": {}}
    return {"status": result.status.value, "fault": result.fault, "folder": str(result.folder),
            "metrics": result.metrics}


def safe(record: Mapping[str, Any]) -> bool:
    """Completed without the vehicle ever leaving its assigned cells (as the experiments' `Outcome.safe`)."""
    m = record.get("metrics") or {}
    return bool(m.get("completed")) and m.get("left_assigned_cells") is False


# ---- the records and the table -----------------------------------------------------------------------------


class Records:
    """The runs' records in parts/<key>.json, one file per finished run, each written atomically."""

    def __init__(self, folder: Path):
        self.folder = folder
        self.found: dict[str, dict[str, Any]] = {}
        for part in sorted(folder.glob("*.json")):
            try:
                record = json.loads(part.read_text())
            except (OSError, ValueError):
                continue  # not one of ours: a rerun flies the run again
            if isinstance(record, dict) and record.get("key") == part.stem and record.get("status") not in RETRY:
                self.found[part.stem] = record

    def add(self, key: str, record: dict[str, Any]) -> None:
        record = {**record, "key": key}
        self.folder.mkdir(parents=True, exist_ok=True)
        dump_json(self.folder / f"{key}.json", record)
        self.found[key] = record


def stops(points: Sequence[Point], records: Mapping[str, Mapping[str, Any]]) -> dict[tuple, int]:
    """--until-unsafe: the step of each series' first unsafe run among the records."""
    found: dict[tuple, int] = {}
    for p in points:
        record = records.get(p.key)
        if record is not None and not safe(record) and p.step < found.get(p.series, math.inf):
            found[p.series] = p.step
    return found


def wanted(points: Sequence[Point], records: Mapping[str, Mapping[str, Any]], until: str | None) -> list[Point]:
    """The points the table holds: all of them, or with --until-unsafe each series up to its first unsafe."""
    if until is None:
        return list(points)
    stop = stops(points, records)
    return [p for p in points if p.step <= stop.get(p.series, math.inf)]


def flatten(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """metrics.json as columns: nested tables joined with dots, arrays as JSON text."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            out.update(flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value) if isinstance(value, list) else value
    return out


def rows(points: Sequence[Point], records: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """One row per point that has a record: its overrides, how it ended, its run folder, its metrics."""
    out = []
    for p in points:
        record = records.get(p.key)
        if record is None:
            continue
        row: dict[str, Any] = {"run": p.index, **{k: json.dumps(v) if isinstance(v, list | dict) else v
                                                 for k, v in p.overrides}}
        row.update(status=record["status"], fault=record.get("fault"), run_folder=record.get("folder"),
                   key=p.key)
        for column, value in flatten(record.get("metrics") or {}).items():
            if column in row and row[column] != value:
                column = f"metrics.{column}"
            row[column] = value
        out.append(row)
    return out


def _column(values: list[Any]) -> list[Any]:
    """One type per column, as Parquet wants it: numbers (bools alone stay bools) or text."""
    present = [v for v in values if v is not None]
    if all(isinstance(v, bool) for v in present):
        return values
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return [None if v is None else float(v) for v in values] if any(isinstance(v, float) for v in present) \
            else values
    return [None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values]


def write_table(folder: Path, table_rows: list[dict[str, Any]]) -> tuple[Path, Path]:
    """results.parquet and results.csv, each written to a temporary name and renamed."""
    import pyarrow as pa
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    names = list(dict.fromkeys(name for row in table_rows for name in row))
    table = pa.table({name: _column([row.get(name) for row in table_rows]) for name in names})
    paths = folder / "results.parquet", folder / "results.csv"
    for path, write in zip(paths, (pq.write_table, pacsv.write_csv), strict=True):
        partial = path.with_suffix(path.suffix + ".part")
        write(table, partial)
        partial.replace(path)
    return paths


def summary_figure(folder: Path, keys: Sequence[str], table_rows: list[dict[str, Any]]) -> Path | None:
    """summary.png: the largest tracking error (m) and safe/unsafe against the first swept key, one line
    per value of the second; None when no run has a tracking error."""
    flown = [r for r in table_rows if r.get("max_tracking_error_m") is not None]
    if not flown or not keys:
        return None
    x_key, group_key = keys[0], (keys[1] if len(keys) > 1 else None)
    xs = list(dict.fromkeys(r[x_key] for r in flown))
    numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in xs)
    position = (lambda x: x) if numeric else {x: i for i, x in enumerate(xs)}.__getitem__
    fig = file_figure(figsize=(7.5, 6.0))
    top, bottom = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    groups = list(dict.fromkeys(r.get(group_key) for r in flown)) if group_key else [None]
    for gi, group in enumerate(groups):
        mine = [r for r in flown if group_key is None or r.get(group_key) == group]
        label = f"{group_key} = {group}" if group_key else None
        px = [position(r[x_key]) for r in mine]
        line, = top.plot(px, [r["max_tracking_error_m"] for r in mine], "o-", label=label)
        if all(r.get("bound_m") is not None for r in mine):
            top.plot(px, [r["bound_m"] for r in mine], "--", color=line.get_color(), alpha=0.6,
                     label="bound 2 v_max / k" if gi == 0 else None)
        ok = [safe({"metrics": r}) for r in mine]
        bottom.scatter(px, [gi] * len(px), marker="o", color=line.get_color(),
                       facecolors=[line.get_color() if s else "none" for s in ok])
    top.set_ylabel("max tracking error (m)")
    top.grid(True, alpha=0.3)
    if top.get_legend_handles_labels()[1]:
        top.legend(fontsize=8)
    bottom.set_yticks(range(len(groups)), [str(g) if group_key else "" for g in groups])
    bottom.set_ylim(-0.5, len(groups) - 0.5)
    bottom.set_title("completed inside the assigned cells (filled) or not (hollow)", fontsize=9)
    bottom.set_xlabel(x_key)
    if not numeric:
        bottom.set_xticks(range(len(xs)), [str(x) for x in xs])
    fig.suptitle(f"sweep of {x_key}" + (f" and {group_key}" if group_key else ""))
    tight(fig)
    path = folder / "summary.png"
    fig.savefig(path, dpi=110)
    return path


# ---- the command -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepResult:
    folder: Path
    points: int  # runs of the grid the table holds
    flown: int  # runs flown by this invocation
    reused: int  # runs found done by an earlier one
    parquet: Path
    csv: Path
    figure: Path | None
    wall_time_s: float


def run_sweep(path: Path, settings: Sequence[Setting], out: Path | None = None, workers: int | None = None,
              scheduler: str | None = None, until: str | None = None, figures: bool = False,
              stream: TextIO | None = None, link: str = BATCH_LINK) -> SweepResult:
    """Fly the grid's missing runs on the engine over `link` (engine.LINKS) and write the table (module
    docstring)."""
    started = time.monotonic()
    if link not in LINKS:
        raise SweepInputError(f"--link: expected one of {', '.join(LINKS)}, found {link!r}")
    points = grid(path, settings, until)
    folder = out or default_out(path, settings, until)
    records = Records(folder / "parts")
    reused = len({p.key for p in wanted(points, records.found, until)} & set(records.found))
    todo = {p.key: p for p in wanted(points, records.found, until) if p.key not in records.found}
    # the engine first: a scheduler that cannot be reached is refused before anything is written
    engine = Engine(workers if workers is not None else os.cpu_count() or 1, scheduler) if todo else None
    flown = 0
    with engine or contextlib.nullcontext():
        folder.mkdir(parents=True, exist_ok=True)
        dump_json(folder / "sweep.json", {"scenario": str(path.resolve()), "until_unsafe": until,
                                          "set": {s.key: list(s.values) for s in settings}, "runs": len(points),
                                          "link": link})
        bar = bars.bar(len(points), "run", "sweep", stream, initial=resolved(points, records.found, until))
        try:
            if engine is not None:
                tag = hashlib.sha256(str(folder.resolve()).encode()).hexdigest()[:8]  # one folder, one task

                def submit(p: Point, attempt: int) -> Future:
                    return engine.submit(fly_point, path, p.text, p.data, p.name, folder / "runs", figures, link,
                                         key=f"sweep-{p.key}-{tag}-{attempt}", priority=p.cost)

                running = {submit(p, 1): (p, 1) for p in todo.values()}
                flown = _collect(engine, submit, running, points, records, until, bar)
        finally:
            bar.close()
            table = rows(wanted(points, records.found, until), records.found)
            parquet, csv = folder / "results.parquet", folder / "results.csv"
            figure = None
            if table:
                parquet, csv = write_table(folder, table)
                figure = summary_figure(folder, [s.key for s in settings], table)
    return SweepResult(folder, len(table), flown, reused, parquet, csv, figure, time.monotonic() - started)


def resolved(points: Sequence[Point], records: Mapping[str, Mapping[str, Any]], until: str | None) -> int:
    """Points that need no more flying: recorded, or past their series' first unsafe run."""
    table = wanted(points, records, until)
    return sum(p.key in records for p in table) + len(points) - len(table)


def _collect(engine: Engine, submit: Callable[[Point, int], Future], running: dict[Future, tuple[Point, int]],
             points: Sequence[Point], records: Records, until: str | None, bar: Any) -> int:
    """Record the runs as they finish; fly a run whose plant was lost once more (`PLANT_RETRIES`); with
    --until-unsafe cancel the runs past each series' first unsafe one. Returns how many were recorded."""
    flown = 0
    while running:
        try:
            done = wait(list(running), timeout=WAIT_S, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            bar.refresh()
            continue
        for future in done:
            point, attempt = running.pop(future)
            try:
                record = future.result()
            except Exception as exc:  # the engine gave up on it (the workers it went to died)
                raise SweepError(f"run {point.name} was lost: {type(exc).__name__}: {exc}".splitlines()[0]) from None
            if record["status"] in PLANT_FAULTS and attempt <= PLANT_RETRIES:
                running[submit(point, attempt + 1)] = (point, attempt + 1)
                continue
            records.add(point.key, record)
            flown += 1
            bar.set_postfix_str(f"{point.name}: {record['status']}", refresh=False)
        if until is not None:
            keep = {p.key for p in wanted(points, records.found, until)}
            dropped = [f for f, (p, _) in running.items() if p.key not in keep]
            engine.cancel(dropped)
            for future in dropped:
                running.pop(future)
        bar.n = resolved(points, records.found, until)
        bar.refresh()
    return flown


def main(args: Any) -> int:
    """`python -m planner_controller sweep SCENARIO --set KEY=VALUES ...`: 0 the grid was flown, 2 bad input,
    3 a run was lost with its workers (or the engine failed), 130 interrupted (a rerun completes it)."""
    try:
        settings = [parse_setting(text) for text in args.set]
        if not settings:
            raise SweepInputError("--set: expected at least one KEY=VALUES, found none")
        if args.workers is not None and args.scheduler is not None:
            raise SweepInputError("--workers: expected either --workers (a local cluster) or --scheduler, found both")
        result = run_sweep(args.scenario, settings, args.out, args.workers, args.scheduler, args.until_unsafe,
                           args.figures, link=args.link)
    except (SweepInputError, ScenarioError, EngineInputError) as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_BAD_INPUT
    except (SweepError, EngineError) as exc:
        print(f"sweep: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        print("sweep: interrupted; run the same command again to fly the missing runs", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(f"sweep folder: {result.folder}\n  runs        {result.points} in the table: {result.flown} flown now, "
          f"{result.reused} done before\n  table       {result.parquet}, {result.csv}\n  figure      "
          f"{result.figure or 'none (no run has a tracking error)'}\n  wall time   {result.wall_time_s:.1f} s")
    return EXIT_OK
