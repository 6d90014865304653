"""The experiments' results: the registry of experiment modules, `Results` (what results.json holds, typed),
and report.md rendered from them.

An experiment is one module of this package with NAME ("E8"), PHASE (1: collected with E1-E6; 2: after them;
flown in one pool either way unless `--schedule phased`), optionally DRAW_COST_S (the CPU seconds its figures
take, so the costlier are drawn first), a frozen record class named NAME, and the functions studies(plan),
collect(collected), summary(results), render(md, results), findings(results) and draw(figures, results).
Adding one: its module, and its line in EXPERIMENTS.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any, TypeVar

from planner_controller.flight.runlog import dump_json
from planner_controller.studies import report
from planner_controller.studies.experiments import e1, e2, e3, e4, e5, e6, e7
from planner_controller.studies.experiments.plan import ExperimentConfig
from planner_controller.studies.experiments.records import (
    SCHEMA_VERSION,
    Figure,
    ResultsError,
    Row,
    from_json,
    to_json,
)

EXPERIMENTS: tuple[ModuleType, ...] = (e1, e2, e3, e4, e5, e6, e7)  # in the report's order

T = TypeVar("T")


def record_type(module: ModuleType) -> type:
    """An experiment module's record class (named as the experiment)."""
    return getattr(module, module.NAME)


def ran(r: Results) -> tuple[ModuleType, ...]:
    """The modules of the experiments that have a record in `r` (all of them but with `--only`), in order."""
    return tuple(m for m in EXPERIMENTS if r.experiments.get(m.NAME) is not None)


@dataclass(frozen=True)
class Results:
    """What results.json holds: the run's settings, one record per experiment, the failed runs, the figures."""

    quick: bool
    workers: int
    link: str  # engine.LINKS: how the runs reached their plants
    wall_time_s: float  # s, from the command's start to E1-E6's last run (with the tuning they need)
    config: ExperimentConfig
    fmus: Mapping[str, str]  # model name -> its FMU, relative to the repository
    run_count: int  # E1-E6's runs flown
    thesis_e1_speeds: Mapping[str, tuple[float, ...]]  # m/s, controller kind -> the thesis's figure speeds
    thesis_e1_error_speeds: tuple[float, ...]  # m/s
    thesis_steady_error: float  # m
    experiments: Mapping[str, Any]  # experiment name -> its record (an experiment not run has none)
    errors: tuple[Row, ...]  # the runs that raised or whose plant failed
    figures: Mapping[str, tuple[Figure, ...]] = field(default_factory=dict)  # report section -> its figures

    def get(self, cls: type[T]) -> T | None:
        """The record of type `cls`, or None when that experiment was not run."""
        return next((x for x in self.experiments.values() if type(x) is cls), None)

    def of(self, cls: type[T]) -> T:
        """The record of type `cls` (the experiment was run)."""
        found = self.get(cls)
        if found is None:
            raise ResultsError(f"results: no {cls.__name__} record")
        return found

    def to_json(self) -> dict[str, Any]:
        """results.json: the fields in order, each experiment's record under its name, and the version."""
        data: dict[str, Any] = {"schema_version": SCHEMA_VERSION}
        for f in dataclasses.fields(self):
            if f.name == "experiments":
                data.update({name: to_json(record) for name, record in self.experiments.items()})
            else:
                data[f.name] = to_json(getattr(self, f.name))
        return data

    @classmethod
    def from_json(cls, data: Any, path: str = "results") -> Results:
        """results.json read back into the records; ResultsError names the first field that does not fit."""
        if not isinstance(data, dict):
            raise ResultsError(f"{path}: expected a table, found {type(data).__name__}")
        if data.get("schema_version") != SCHEMA_VERSION:
            raise ResultsError(f"{path}.schema_version: expected {SCHEMA_VERSION}, "
                               f"found {data.get('schema_version')!r}")
        records = {m.NAME: from_json(record_type(m), data[m.NAME], f"{path}.{m.NAME}")
                   for m in EXPERIMENTS if data.get(m.NAME) is not None}
        hints = typing.get_type_hints(cls)
        fields = {f.name: from_json(hints[f.name], data[f.name], f"{path}.{f.name}")
                  for f in dataclasses.fields(cls) if f.name != "experiments" and f.name in data}
        missing = [f.name for f in dataclasses.fields(cls)
                   if f.name not in fields and f.name != "experiments" and f.default_factory is dataclasses.MISSING]
        if missing:
            raise ResultsError(f"{path}: needs {', '.join(missing)}, found none")
        return cls(**fields, experiments=records)


def load(path: Path) -> Results:
    """A results.json file as records (ResultsError for one that does not hold them)."""
    return Results.from_json(json.loads(Path(path).read_text()))


# ---- report.md --------------------------------------------------------------------------------------------


def render(results: Results | Mapping[str, Any], links: bool = True) -> str:
    """report.md from the results (or results.json's data); with `links`, each row links to its run."""
    r = results if isinstance(results, Results) else Results.from_json(results)
    md = report.Markdown(links)
    modules = ran(r)
    run = [m.NAME for m in modules]
    every = len(run) == len(EXPERIMENTS)
    e6_, e7_ = r.get(e6.E6), r.get(e7.E7)
    tuned = e6_ is not None and any(t.wall_time_s > 0 for t in e6_.tuning.kinds.values())  # not given gains
    if e7_ and not any(m.PHASE == 1 for m in modules):  # E7 alone: its runs, its time
        report.header(md, r.quick, e7_.run_count, r.workers, e7_.wall_time_s, run, tuned=False)
    else:
        report.header(md, r.quick, r.run_count, r.workers, r.wall_time_s, None if every else run, tuned)
    e7.render_verdicts(md, r, f"{run[0]}-{run[-1]}" if every else ", ".join(run))
    if summary := [line for m in modules for line in m.summary(r)]:
        md.add("## Summary")
        md.table(["experiment", "thesis", "ours"], summary)
    for m in modules:
        m.render(md, r)
    md.add("## Where our numbers differ from the thesis's, and why", "",
           *[line for m in modules for line in m.findings(r)])
    report.paragraph(md, report.DIFFERENCES)
    if r.errors:
        md.add("## Runs that failed", "")
        md.table(["run", "status", "what happened", "folder"],
                 [[e.name, report.fmt(e.values.get("status")), e.error, md.run(e) if e.run else "none"]
                  for e in r.errors])
    report.paragraph(md, report.REPRODUCE)
    return "\n".join(md.lines)


def write(folder: Path, results: Results) -> Path:
    """results.json and report.md into the experiments folder (figures drawn already); returns report.md."""
    dump_json(folder / report.RESULTS, results.to_json())
    path = folder / report.REPORT
    path.write_text(render(results, links=True))
    return path


def publish(folder: Path, dest: Path) -> Path:
    """The committed copy: report.md without run links, its figures and results.json, into `dest`."""
    results = load(Path(folder) / report.RESULTS)
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    if (dest / report.FIGURES).exists():
        shutil.rmtree(dest / report.FIGURES)
    (dest / report.FIGURES).mkdir()
    for items in results.figures.values():
        for item in items:
            shutil.copy2(Path(folder) / item.file, dest / item.file)
    shutil.copy2(Path(folder) / report.RESULTS, dest / report.RESULTS)
    path = dest / report.REPORT
    path.write_text(render(results, links=False))
    return path
