"""The public Python API, re-exported by `planner_controller` (see its docstring for an example).

Everything here is a thin layer over the modules the command line uses: `load_scenario` goes through the
scenario reader of scenario.py (a dict is written out as TOML text and read back, so it is validated exactly
like a file and the run folder keeps a scenario.toml that can be run again), `fly` through
runtime.run_route, `replay_run` through replay.py, `tune_gains` through tune.py and `run_sweep` through
sweep.py. (They are not called `replay`, `tune` and `sweep`: the package's modules of those names would
shadow them as soon as they are imported.)
"""

from __future__ import annotations

import json
import math
import numbers
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner_controller.exits import ExitStatus
from planner_controller.grid import cell_of
from planner_controller.scenario import MAX_FILE_BYTES, Scenario, ScenarioError, _parse, from_data, parse_bytes

if TYPE_CHECKING:
    import pandas

    from planner_controller.studies.sweep import SweepResult
    from planner_controller.studies.tune import TuneResult

LINKS = ("udp", "inproc")  # how the controller talks to the plant: runtime.LINKS (the plant process, or in process)
DICT_SOURCE = Path("<dict>")  # names a scenario given as a dict in error messages
BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")


# ---- scenarios ---------------------------------------------------------------------------------------------


def _toml_key(key: Any, where: str) -> str:
    if not isinstance(key, str):
        raise ScenarioError(DICT_SOURCE, where or "(top level)", "string keys", f"key {key!r}")
    return key if BARE_KEY.fullmatch(key) else _toml_string(key, where or "(top level)")


def _toml_string(text: str, where: str) -> str:
    if any(0xD800 <= ord(c) <= 0xDFFF for c in text):
        raise ScenarioError(DICT_SOURCE, where, "a string of Unicode characters", "a lone surrogate")
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")


def _toml_value(value: Any, where: str) -> str:
    """One value as TOML (tables inline), or ScenarioError naming `where` for what TOML cannot hold."""
    if isinstance(value, bool | np.bool_):
        return "true" if value else "false"
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        number = float(value)
        return repr(number) if math.isfinite(number) else ("nan" if math.isnan(number) else
                                                             ("inf" if number > 0 else "-inf"))
    if isinstance(value, str):
        return _toml_string(value, where)
    if isinstance(value, Mapping):
        items = [f"{_toml_key(k, where)} = {_toml_value(v, f'{where}.{k}')}" for k, v in value.items()]
        return "{" + ", ".join(items) + "}"
    if isinstance(value, list | tuple | np.ndarray):
        return "[" + ", ".join(_toml_value(v, f"{where}[{i}]") for i, v in enumerate(value)) + "]"
    raise ScenarioError(DICT_SOURCE, where, "a TOML value (string, number, boolean, array or table)",
                        type(value).__name__)


def toml_text(data: Mapping[str, Any]) -> str:
    """A scenario dict as TOML text: a [section] per top-level table, every deeper table inline."""
    lines: list[str] = []
    tables = []
    for key, value in data.items():
        if isinstance(value, Mapping):
            tables.append((key, value))
        else:
            lines.append(f"{_toml_key(key, '')} = {_toml_value(value, str(key))}")
    for key, table in tables:
        lines += ["", f"[{_toml_key(key, '')}]"]
        lines += [f"{_toml_key(k, key)} = {_toml_value(v, f'{key}.{k}')}" for k, v in table.items()]
    return "\n".join(lines) + "\n"


def _override(data: dict[str, Any], dotted: str, value: Any, source: Path) -> None:
    """Set data[a][b][c] = value for dotted = "a.b.c", making the tables on the way."""
    parts = dotted.split(".")
    if not all(parts):
        raise ScenarioError(source, f"overrides[{dotted!r}]", "a dotted key such as vehicle.v_max",
                            repr(dotted))
    table = data
    for i, part in enumerate(parts[:-1]):
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise ScenarioError(source, ".".join(parts[:i + 1]), f"a table to hold {dotted}",
                                type(nxt).__name__)
        table = nxt
    table[parts[-1]] = value


def load_scenario(source: str | Path | Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> Scenario:
    """A validated scenario from a TOML file or from a dict of the same shape, with `overrides` applied
    first (dotted keys: ``{"vehicle.v_max": 1.0, "run.duration": 20}``).

    A dict's relative paths (plant.fmu, controller.gains) are relative to the working directory. Raises
    ScenarioError (a ValueError; one line naming the field) for anything a file would be refused for; a
    mission's meaning (its formula against the requests, the caps) is checked once, by
    `Scenario.compile_mission`, which `fly` calls before it makes the run folder.
    docs/scenarios.md lists every key.
    """
    if isinstance(source, Mapping):
        path, text, data = DICT_SOURCE, None, {"name": "scenario", **source}
    else:
        path = Path(source)
        text, data = _parse(path)
    for dotted, value in (overrides or {}).items():
        _override(data, dotted, value, path)
    if text is None or overrides:
        try:
            raw = toml_text(data).encode("utf-8")
        except RecursionError:
            raise ScenarioError(path, "(syntax)", "tables and arrays nested a few hundred deep at most",
                                "deeper nesting") from None
        if len(raw) > MAX_FILE_BYTES:
            raise ScenarioError(path, "(file)", f"a scenario of at most {MAX_FILE_BYTES} bytes as TOML",
                                f"{len(raw)} bytes")
        text, data = parse_bytes(path, raw)  # as a file's bytes are read: the same checks
    return from_data(path, text, data)


# ---- runs --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Run:
    """A flown run and its folder. `trace` and `events` are read from the folder when first asked for."""

    folder: Path
    status: ExitStatus
    metrics: dict[str, Any]  # metrics.json
    fault: str | None = None  # one line, when the run ended by a fault
    scenario: Scenario | None = None  # what was flown (None for a run opened from its folder)
    recording: Path | None = None  # recording.rrd, if one was written
    recording_error: str | None = None  # why the recording could not be written, if it could not

    @classmethod
    def open(cls, folder: str | Path) -> Run:
        """A run from its folder (any earlier run, flown from the command line or here)."""
        folder = Path(folder)
        metrics = json.loads((folder / "metrics.json").read_text())
        recording = folder / "recording.rrd"
        return cls(folder, ExitStatus(metrics["status"]), metrics,
                   recording=recording if recording.is_file() else None)

    @property
    def completed(self) -> bool:
        return self.status.completed

    @cached_property
    def trace(self) -> dict[str, np.ndarray]:
        """The trace as one array per column (t, z_x ... bound; docs/architecture.md lists them)."""
        from planner_controller.flight.runlog import read_trace

        return read_trace(self.folder)

    @cached_property
    def events(self) -> list[dict[str, Any]]:
        """events.jsonl, one dict per event, in order."""
        from planner_controller.flight.recording import read_events

        return read_events(self.folder / "events.jsonl")

    def replay(self, fmu: str | Path | None = None) -> Replay:
        """This run's commands re-sent, open loop, to `fmu` (default: the FMU it flew); see replay_run."""
        return replay_run(self, fmu)

    def to_pandas(self) -> pandas.DataFrame:
        """The trace as a pandas DataFrame (pandas is not a dependency of this package)."""
        try:
            import pandas
        except ImportError:
            raise ImportError("Run.to_pandas() needs pandas: pip install pandas (Run.trace has the same "
                              "columns as numpy arrays)") from None
        return pandas.DataFrame(self.trace)

    def plot(self, kind: str = "trajectory_3d", path: str | Path | None = None, dpi: int | None = None):
        """One of the run's figures: "trajectory_3d", "trajectory_xy" or "tracking_error". Returns the open
        matplotlib figure, or writes it to `path` (its suffix sets the format) and returns None."""
        from planner_controller.flight import plots, runtime
        from planner_controller.flight.figure_style import DEFAULT_DPI

        kinds = ("trajectory_3d", "trajectory_xy", "tracking_error")
        if kind not in kinds:
            raise ValueError(f"kind: expected one of {', '.join(kinds)}, found {kind!r}")
        trace = self.trace
        if len(trace["t"]) < 2:
            raise ValueError(f"{self.folder}: the run recorded {len(trace['t'])} tick(s), too few to plot")
        path = Path(path) if path is not None else None
        dpi = dpi or DEFAULT_DPI
        m = self.metrics
        title = runtime.figure_title(m["scenario"], m["controller"], m["v_max"], self.status)
        if kind == "tracking_error":
            bound = self.metrics.get("bound_m")
            return plots.tracking_error(path, {"$|r - z|$": (trace["t"], trace["error"])}, bound, title, dpi=dpi)
        z = np.column_stack([trace["z_x"], trace["z_y"], trace["z_z"]])
        r = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
        h, cells = 1.0, {}
        if self.scenario is not None:
            h = self.scenario.environment.cell_size
            visited = {cell_of(p, h) for p in z}
            cells = runtime.figure_cells(self.scenario, visited)
        draw = plots.trajectory_3d if kind == "trajectory_3d" else plots.trajectory_xy
        return draw(path, z, r, h, title=title, dpi=dpi, **cells)


class _Observers:
    """Several run observers as one."""

    def __init__(self, *observers):
        self.observers = [o for o in observers if o is not None]

    def started(self, run) -> None:
        for observer in self.observers:
            observer.started(run)

    def stopped(self) -> None:
        for observer in self.observers:
            observer.stopped()


def _first_line(exc: BaseException) -> str:
    """An exception's message, cut to one line (some libraries' errors run over several)."""
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else ""


def _warn(message: str) -> None:
    print(f"planner_controller: {message}", file=sys.stderr)


def fly(scenario: Scenario | str | Path | Mapping[str, Any], *, fmu: str | Path | None = None,
        mode: str | None = None, link: str = "udp", out: str | Path = "runs", plant: tuple[str, int] | None = None,
        recording: bool = True, view: bool = False, progress: bool = False, figures: bool = True,
        figure_format: str = "png", dpi: int | None = None, gif: bool = False, key: bytes | None = None) -> Run:
    """Fly a scenario (a Scenario, a file or a dict for `load_scenario`) and return its Run.

    fmu: the plant FMU (default: the scenario's); mode: "lockstep" or "realtime" (default: the scenario's);
    link: how the controller reaches the plant ("udp": the plant process on loopback); out: where the run
    folder goes; plant: (host, port) of a running plant instead of one started here; recording: write
    recording.rrd (a failure to record is a warning, never a lost run); view: open the Rerun viewer and
    stream the run to it live; progress: a progress line on stdout if it is a terminal; figures,
    figure_format ("png", "svg", "pdf"), dpi and gif: the run's figures; key: the 32-byte link key
    (default: a fresh one for a plant started here, none for a running `plant`; protocol.auth.load_key reads
    a key file). Bad input (an FMU that does not
    exist, say) is a Run whose status is BAD_INPUT and whose fault says why.
    """
    from planner_controller.flight import runtime
    from planner_controller.flight.figure_style import DEFAULT_DPI, FigureStyle

    if link not in LINKS:
        raise ValueError(f"link: expected one of {', '.join(LINKS)}, found {link!r}")
    style = FigureStyle(figure_format, DEFAULT_DPI if dpi is None else dpi, gif)
    if not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    live = None
    if view:
        try:
            from planner_controller.flight.recording import LiveView

            live = LiveView(scenario)
        except Exception as exc:  # no viewer binary, no display: the run flies without it
            _warn(f"--view: the Rerun viewer could not be opened ({type(exc).__name__}: {_first_line(exc)})")
    line = None
    if progress:
        from planner_controller.flight.progress import ProgressLine

        line = ProgressLine(sys.stdout)
    observer = _Observers(line, live) if (line or live) else None
    result = runtime.run_route(scenario, Path(out), mode, Path(fmu) if fmu is not None else None, plant,
                               figures=figures, key=key, observer=observer, style=style, link=link)
    if live is not None:
        try:
            live.close(result.folder)
        except Exception as exc:
            _warn(f"--view: the live view failed ({type(exc).__name__}: {_first_line(exc)})")
    written, error = None, None
    if recording:
        try:
            from planner_controller.flight.recording import record

            written = record(result.folder, scenario)
        except Exception as exc:  # the run folder is complete already; a recording is an extra
            error = f"{type(exc).__name__}: {_first_line(exc)}"
            _warn(f"{result.folder}: recording.rrd not written ({error})")
    return Run(result.folder, result.status, result.metrics, result.fault, scenario, written, error)


# ---- replay and tune ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Replay:
    """A replay of a run's commands, open loop, on an FMU."""

    folder: Path  # RUN_DIR/replay-<model>-<stamp>/
    comparison: dict[str, Any]  # comparison.json: identical, max and RMS position difference (m), ...


def replay_run(run: Run | str | Path, fmu: str | Path | None = None) -> Replay:
    """Re-send a run's recorded COMMANDs to `fmu` (default: the FMU the run used) and compare the states.
    Raises replay.ReplayError (one line) for a folder that cannot be replayed."""
    from planner_controller.flight import replay as replaying

    folder = run.folder if isinstance(run, Run) else Path(run)
    out, comparison = replaying.replay(folder, Path(fmu) if fmu is not None else None)
    return Replay(out, comparison)


def tune_gains(controller: str, objective: str = "ramp",
               scenario: Scenario | str | Path | Mapping[str, Any] | None = None, fmu: str | Path | None = None,
               seed: int = 1, workers: int = 1, max_evals: int | None = None) -> TuneResult:
    """Tune the gains of a registered law ("asr", "pd": laws.py) on the FMU, for the "ramp" (thesis section
    6.2) or "route" objective (the fastest safe v_max on the scenario's route). The result's `.gains` is a
    dict of the tuned keys. Raises tune.TuneError (a ValueError, one line) for bad input. With workers > 1 the
    workers start from a fork server (studies/forkserver.py), which imports the calling script's main module
    again: keep a script's top level under `if __name__ == "__main__":`."""
    from planner_controller.studies import tune as tuning

    if scenario is not None and not isinstance(scenario, Scenario):
        scenario = load_scenario(scenario)
    options = tuning.TuneOptions(seed=seed, workers=workers, max_evals=max_evals)
    problem = tuning.problem_for(controller, objective, scenario, Path(fmu) if fmu is not None else None)
    try:
        return tuning.tune(problem, options)
    finally:
        tuning.close_plants()


def run_sweep(scenario: str | Path, settings: Sequence[str] | Mapping[str, Sequence[Any]], *,
          out: str | Path | None = None, workers: int | None = None, scheduler: str | None = None,
          until_unsafe: str | None = None, link: str = "inproc") -> SweepResult:
    """Fly the product grid of `settings` over a scenario file on the Dask engine, as `sweep` on the command
    line does, and return where its table went (`.parquet`, `.csv`, `.figure`, `.folder`).

    settings: "KEY=VALUES" strings as `--set` takes them ("vehicle.v_max=0.4:1.6:0.2", "controller.kind=asr,pd"),
    or a mapping from a dotted key to its values. scheduler: "tcp://HOST:PORT" of a running Dask scheduler
    (default: a local cluster of `workers` processes). until_unsafe: the swept key whose series stops at its
    first unsafe run. link: "inproc" (each worker steps the FMU in its own process) or "udp" (a plant process
    per FMU and worker). A rerun into the same `out` flies only the missing runs. Raises sweep.SweepInputError
    (a ValueError, one line) for a bad setting or link. A local cluster's workers start from a fork server, which
    imports the calling script's main module again: keep a script's top level under `if __name__ == "__main__":`.
    """
    from planner_controller.studies import sweep as sweeping

    if isinstance(settings, Mapping):
        texts = [f"{key}={','.join(str(v) for v in values)}" for key, values in settings.items()]
    else:
        texts = list(settings)
    parsed = [sweeping.parse_setting(text) for text in texts]
    return sweeping.run_sweep(Path(scenario), parsed, Path(out) if out is not None else None, workers, scheduler,
                              until_unsafe, link=link)
