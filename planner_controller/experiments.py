"""The thesis's chapter-6 experiments, and what goes beyond them, in one command (`experiments`).

- E1 (section 6.2, figures 16-34): the highest safe v_max on the comparison route, ASR and PD.
- E2 (figures 40-42): the tracking error against the bound 2 v_max / k on the ten Appendix-A routes.
- E3 (figures 35-36): the narrow passage at 0.8 m/s, ASR and PD.
- E4 (figures 37-39): the surveillance mission: verification, trajectory, error, steady error after turns.
- E5 (figure 43): the fine-resolution area: trajectory and mode switches.
- E6 (beyond the thesis): the highest safe v_max against the interface's time scale k on the quadrotor, with
  the defaults and with the gains of the tuning command; the bound as a theorem on the double-integrator FMU.

Every run is a lockstep run with its own run folder under one experiments folder. The runs are spread over
worker processes, each of which steps the FMU in its own process (`--link inproc`, the default) or keeps one
plant process per FMU and reuses it for all its runs (`--link udp`); both links fly the same runs. Once every run
is done, `collect` reads every number back from the run folders into results.json, `report_figures` draws the
figures and `report` writes report.md. The jobs and studies are in batch.py, the engine (Dask) in engine.py.

"Safe" (E1, E6) means the run completed (reached its goal) and the vehicle never left the assigned cells;
the highest safe v_max of a sweep is the highest grid speed at which the run, and the run at every lower grid
speed, was safe (`report.max_safe_speed`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import importlib.util
import json
import subprocess
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from planner_controller import conditions, report, report_figures
from planner_controller.batch import (
    RESULT_TIMEOUT_S,
    ExperimentInputError,
    Job,
    Outcome,
    Runner,
    Study,
    Tally,
    WorkerDied,
    all_at_once,
    until_unsafe,
)
from planner_controller.engine import BATCH_LINK, LINKS, Engine, EngineInputError
from planner_controller.laws import THESIS_LAWS, law_class
from planner_controller.runlog import new_run_dir
from planner_controller.scenario import REPO_ROOT, ControllerSpec, Scenario, ScenarioError, load
from planner_controller.vector_field import DEFAULT_GAINS
from plant_fmu import build

SCENARIOS = REPO_ROOT / "scenarios"
ROUTES_DIR = SCENARIOS / "routes"
COMPARISON = ROUTES_DIR / "comparison.toml"
NARROW_MISSION = SCENARIOS / "narrow_passage.toml"
NARROW_ROUTE = SCENARIOS / "narrow_passage_route.toml"
SURVEILLANCE = SCENARIOS / "surveillance.toml"
FINE_AREA = SCENARIOS / "fine_area.toml"

GRID = tuple(round(0.1 * n, 1) for n in range(2, 31))  # m/s, v_max of Sigma_k: 0.2, 0.3, ..., 3.0
ASR, PD = THESIS_LAWS  # the laws E1, E3, E6 and E7 compare
THESIS_MAX_SAFE = {ASR: 1.4, PD: 0.9}  # m/s, thesis section 6.2
THESIS_E1_SPEEDS = {ASR: (0.4, 0.8, 1.2, 1.4), PD: (0.4, 0.6, 0.8, 0.9)}  # m/s, figures 16-19 and 25-28
THESIS_E1_ERROR_SPEEDS = (0.3, 1.4)  # m/s, figures 33 and 34 (ASR)
# m/s, the E1 runs that draw their own figures
E1_FIGURES = {ASR: (*THESIS_E1_SPEEDS[ASR], *THESIS_E1_ERROR_SPEEDS), PD: THESIS_E1_SPEEDS[PD]}
THESIS_STEADY_ERROR = 0.15  # m, section 6.3 ("the error tends to be stabilized at about 0.15")
E3_SPEED = 0.8  # m/s, figures 35 and 36
MARGIN_S = 15.0  # s added to a route's expected flight time for its time limit
TUNED_KINDS = THESIS_LAWS
TUNE_OBJECTIVE = "ramp"  # the thesis's own objective (section 6.2): independent of the E6 sweeps it feeds


@dataclass(frozen=True)
class ExperimentConfig:
    """Which runs the experiments make (`FULL` and `QUICK`)."""

    quick: bool
    grid: tuple[float, ...]  # m/s, ascending: the E1 and E6 sweep speeds
    routes: tuple[str, ...]  # file names in scenarios/routes: E2 and the double-integrator check
    e2_speeds: tuple[float, ...]  # m/s
    e6_k: tuple[float, ...]  # 1/s, interface time scales of the quadrotor sweeps
    di_speeds: tuple[float, ...]  # m/s, double-integrator check
    di_k: tuple[float, ...]  # 1/s, double-integrator check
    mission_duration: float | None  # s, cap on the mission runs (E3 to E5); None: each scenario's own
    tune: bool  # run the tuning command for E6's tuned gains

    def __post_init__(self) -> None:
        for name in ("grid", "routes", "e2_speeds", "e6_k", "di_speeds", "di_k"):
            if not getattr(self, name):
                raise ValueError(f"experiment config: {name} must not be empty")
        for name in ("grid", "e2_speeds", "e6_k", "di_speeds", "di_k"):
            values = getattr(self, name)
            if any(not value > 0.0 for value in values):
                raise ValueError(f"experiment config: {name} must hold values > 0, found {values}")
        if any(b <= a for a, b in zip(self.grid, self.grid[1:], strict=False)):
            raise ValueError(f"experiment config: grid must be strictly ascending, found {self.grid}")
        cap = self.mission_duration
        if cap is not None and not cap > 0.0:
            raise ValueError(f"experiment config: mission_duration must be > 0 s, found {cap}")


ALL_ROUTES = tuple(sorted(p.name for p in ROUTES_DIR.glob("[0-9][0-9]_*.toml")))
FULL = ExperimentConfig(quick=False, grid=GRID, routes=ALL_ROUTES, e2_speeds=(0.3, 0.6, 0.9),
                        e6_k=(0.5, 1.0, 1.5, 2.0, 3.0), di_speeds=(0.3, 0.9, 1.4), di_k=(0.5, 1.0, 2.0),
                        mission_duration=None, tune=True)
QUICK = ExperimentConfig(quick=True, grid=(0.9, 1.5), routes=ALL_ROUTES[:2], e2_speeds=(0.6, 0.9),
                         e6_k=(1.0, 2.0), di_speeds=(0.6, 1.4), di_k=(1.0, 2.0), mission_duration=40.0,
                         tune=False)


# ---- the tuned gains --------------------------------------------------------------------------------------

PROBE = """\
# Written by the experiments command to load a gains file exactly as a scenario's `gains = "..."` does (so the
# scenario loader validates it); not a scenario to fly.
[environment]
shape = [1, 1, 1]

[route]
cells = [[0, 0, 0]]

[controller]
gains = {gains}
"""


def controller_from_gains(gains: Path, probe: Path) -> ControllerSpec:
    """The controller section a gains file gives, through the scenario loader (raises ScenarioError)."""
    probe.write_text(PROBE.format(gains=json.dumps(str(gains.resolve()))))
    return load(probe).controller


@dataclass(frozen=True)
class Tuned:
    """What the tuning command gave for one controller kind."""

    kind: str  # a registered law's name
    controller: ControllerSpec | None  # None when tuning failed
    gains: Path | None  # the gains file it wrote
    log: Path | None  # its output
    wall_time_s: float
    error: str | None  # one line, when there are no tuned gains


def tuning_available() -> bool:
    """Whether this checkout has the tuning command (`python -m planner_controller tune`)."""
    return importlib.util.find_spec("planner_controller.tune") is not None


def tune(kind: str, folder: Path) -> Tuned:
    """Run `python -m planner_controller tune --controller KIND --objective ramp` into folder/tune/KIND."""
    out = folder / "tune" / kind
    out.mkdir(parents=True)
    log = folder / "tune" / f"{kind}.log"
    command = [sys.executable, "-m", "planner_controller", "tune", "--controller", kind,
               "--objective", TUNE_OBJECTIVE, "--out", str(out)]
    started = time.monotonic()
    with open(log, "w") as f:
        code = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, cwd=REPO_ROOT, check=False)
    wall = time.monotonic() - started
    if code.returncode != 0:
        last = (log.read_text().strip().splitlines() or [""])[-1]
        return Tuned(kind, None, None, log, wall, f"tune exited with code {code.returncode}: {last}")
    probe = folder / "tune" / f"{kind}-probe.toml"
    for candidate in sorted(out.rglob("*.toml")):
        try:
            return Tuned(kind, controller_from_gains(candidate, probe), candidate, log, wall, None)
        except ScenarioError:
            continue  # not a gains file (a scenario, a report)
    return Tuned(kind, None, None, log, wall, f"tune wrote no gains file under {out}")


def given_gains(gains: Mapping[str, Path], folder: Path) -> dict[str, Tuned]:
    """Tuned gains from existing gains files (kind -> file) instead of running the tuning command."""
    (folder / "tune").mkdir(exist_ok=True)
    return {kind: Tuned(kind, controller_from_gains(path, folder / "tune" / f"{kind}-probe.toml"), path, None,
                        0.0, None) for kind, path in gains.items()}


# ---- the experiments --------------------------------------------------------------------------------------


class Plan:
    """Builds the jobs of every experiment, and knows their scenarios."""

    def __init__(self, folder: Path, config: ExperimentConfig, fmus: Mapping[str, Path], link: str = BATCH_LINK):
        self.folder = folder
        self.config = config
        self.fmus = fmus
        self.link = link  # engine.LINKS: how every job reaches its plant
        self._loaded: dict[Path, Scenario] = {}

    def scenario(self, path: Path) -> Scenario:
        """A scenario file, loaded once."""
        if path not in self._loaded:
            self._loaded[path] = load(path)
        return self._loaded[path]

    def route_job(self, path: Path, v_max: float, controller: ControllerSpec, out: str, tag: str = "",
                  fmu: str = "quadrotor", figures: bool = False) -> Job:
        """A fixed route at v_max, with a time limit of its expected flight time plus MARGIN_S. Its name gives
        the interface's time scale k, which the E6 sweeps vary (the section's k, whatever the kind)."""
        s = self.scenario(path)
        flight = len(s.route) * s.environment.cell_size / (DEFAULT_GAINS.exit_ratio * v_max)
        name = f"{s.name}-{controller.kind}{tag}-v{v_max:g}-k{controller.params['k']:g}"
        return Job(path, name, self.folder / out, self.fmus[fmu], v_max, controller,
                   round(flight + MARGIN_S, 3), figures, flight, self.link)

    def mission_job(self, path: Path, out: str, kind: str | None = None, v_max: float | None = None) -> Job:
        """A scenario flown as its file says, except for the controller kind, v_max and the quick cap."""
        s = self.scenario(path)
        controller = s.controller.changed(kind)
        speed = v_max or s.vehicle.v_max
        cap = self.config.mission_duration
        duration = s.run.duration if cap is None else min(cap, s.run.duration)
        return Job(path, f"{s.name}-{controller.kind}-v{speed:g}", self.folder / out, self.fmus["quadrotor"],
                   speed, controller, duration, True, duration, self.link)

    def asr(self, path: Path, **changes: Any) -> ControllerSpec:
        """The scenario's controller section as the ASR interface, with `changes` (e.g. k)."""
        return self.scenario(path).controller.changed(ASR, **changes)

    def sweep(self, controller: ControllerSpec, out: str, tag: str = "",
              figures: Iterable[float] = ()) -> list[Job]:
        """The comparison route at every grid speed; the runs at `figures` speeds write their own PNGs."""
        shown = set(figures)
        return [self.route_job(COMPARISON, v, controller, out, tag, figures=v in shown)
                for v in self.config.grid]


def optional_scenario(plan: Plan, path: Path) -> str | None:
    """Why a scenario of E3-E5 cannot be flown (missing, or not loadable yet), or None."""
    if not path.is_file():
        return f"{path.relative_to(REPO_ROOT)} does not exist (it comes with the mission planner)"
    try:
        plan.scenario(path)
    except ScenarioError as exc:
        return str(exc)
    return None


def e1_studies(plan: Plan) -> dict[str, Study]:
    """E1: the full grid on the comparison route, for ASR and for PD (figures at the thesis's speeds)."""
    studies = {}
    for kind in THESIS_LAWS:
        controller = plan.scenario(COMPARISON).controller.changed(kind)
        jobs = plan.sweep(controller, "e1", figures=E1_FIGURES[kind])
        studies[f"E1 {kind}"] = Study(f"E1 {kind}", all_at_once(jobs), len(jobs), sequential=False,
                                      possible=tuple(jobs))
    return studies


def e2_study(plan: Plan) -> Study:
    """E2: the ASR on every Appendix-A route at every E2 speed."""
    jobs = [plan.route_job(ROUTES_DIR / route, v, plan.asr(ROUTES_DIR / route), "e2")
            for v in plan.config.e2_speeds for route in plan.config.routes]
    return Study("E2", all_at_once(jobs), len(jobs), sequential=False, possible=tuple(jobs))


def e3_source(plan: Plan) -> tuple[Path, str | None]:
    """E3's narrow passage: the mission if it can be flown, else the fixed route; and why not the mission."""
    why = optional_scenario(plan, NARROW_MISSION)
    return (NARROW_ROUTE, why) if why else (NARROW_MISSION, None)


def e3_study(plan: Plan) -> Study:
    """E3: the narrow passage at E3_SPEED, ASR and PD."""
    path, _ = e3_source(plan)
    s = plan.scenario(path)
    if path == NARROW_ROUTE:
        jobs = [plan.route_job(path, E3_SPEED, s.controller.changed(kind), "e3", figures=True)
                for kind in THESIS_LAWS]
    else:
        jobs = [plan.mission_job(path, "e3", kind, E3_SPEED) for kind in THESIS_LAWS]
    return Study("E3", all_at_once(jobs), len(jobs), sequential=False, possible=tuple(jobs))


def mission_study(plan: Plan, name: str, path: Path, out: str) -> Study | None:
    """E4 or E5: the scenario as its file says (None when it cannot be flown, `optional_scenario`)."""
    if optional_scenario(plan, path):
        return None
    jobs = (plan.mission_job(path, out),)
    return Study(name, all_at_once(jobs), 1, sequential=False, possible=jobs)


def k_sweeps(plan: Plan, base: ControllerSpec, label: str, ks: Iterable[float]) -> dict[str, Study]:
    """E6: one sweep per time scale k, each stopping at its first unsafe speed."""
    studies = {}
    for k in ks:
        jobs = plan.sweep(base.changed(ASR, k=k), "e6", tag=f"-{label}")
        name = f"E6 {label} k={k:g}"
        studies[name] = Study(name, until_unsafe(jobs), len(jobs), sequential=True, possible=tuple(jobs))
    return studies


def tuned_studies(plan: Plan, tuned: Mapping[str, Tuned]) -> dict[str, Study]:
    """E6 with the tuned gains: the ASR's tuned alpha at every k (and at its tuned k), PD's tuned gains."""
    studies: dict[str, Study] = {}
    asr = tuned.get(ASR)
    if asr is not None and asr.controller is not None:
        ks = sorted({*plan.config.e6_k, asr.controller.params["k"]})
        studies.update(k_sweeps(plan, asr.controller, "tuned", ks))
    pd = tuned.get(PD)
    if pd is not None and pd.controller is not None:
        jobs = plan.sweep(pd.controller.changed(PD), "e6", tag="-tuned")
        studies["E6 pd tuned"] = Study("E6 pd tuned", until_unsafe(jobs), len(jobs), sequential=True,
                                       possible=tuple(jobs))
    return studies


def di_study(plan: Plan) -> Study:
    """E6 on the double integrator: every Appendix-A route at every (k, v_max) of the config."""
    jobs = [plan.route_job(ROUTES_DIR / route, v, plan.asr(ROUTES_DIR / route, k=k), "e6-di", tag="-di",
                           fmu="double_integrator")
            for k in plan.config.di_k for v in plan.config.di_speeds for route in plan.config.routes]
    return Study("E6 double integrator", all_at_once(jobs), len(jobs), sequential=False, possible=tuple(jobs))


def experiment_folder(out: Path | None) -> Path:
    """runs/experiments-<UTC stamp>/, or `out` (which must be empty or not exist yet)."""
    if out is None:
        return new_run_dir(REPO_ROOT / "runs", "experiments")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExperimentInputError(f"{out}: --out: expected an empty or new folder, found a non-empty one")
    out.mkdir(parents=True, exist_ok=True)
    return out


@dataclass(frozen=True)
class ExperimentResult:
    """What `run_experiments` made."""

    folder: Path  # the experiments folder
    report: Path  # its report.md
    results: dict[str, Any]  # what results.json holds
    wall_time_s: float
    errors: int  # runs that raised, or ended by a fault of the plant


def run_experiments(out: Path | None = None, config: ExperimentConfig = FULL, workers: int = 2,
                    gains: Mapping[str, Path] | None = None, stream: TextIO = sys.stderr,
                    link: str = BATCH_LINK) -> ExperimentResult:
    """Run every experiment and write the report; `gains` (kind -> gains file) replaces the tuning command;
    `link` (engine.LINKS): how the runs reach their plants."""
    if link not in LINKS:
        raise ExperimentInputError(f"--link: expected one of {', '.join(LINKS)}, found {link!r}")
    folder = experiment_folder(out)
    started = time.monotonic()
    fmus = {name: build.build(name) for name in build.MODELS}
    plan = Plan(folder, config, fmus, link)
    studies = {**e1_studies(plan), "E2": e2_study(plan), "E3": e3_study(plan)}
    for name, path, out_name in (("E4", SURVEILLANCE, "e4"), ("E5", FINE_AREA, "e5")):
        study = mission_study(plan, name, path, out_name)
        if study is not None:
            studies[name] = study
    studies.update(k_sweeps(plan, plan.asr(COMPARISON), "defaults", config.e6_k))
    studies["E6 double integrator"] = di_study(plan)

    tuned: dict[str, Tuned] = given_gains(gains, folder) if gains is not None else {}
    tuning_note = None
    if gains is None and not config.tune:
        tuning_note = "not run with --quick (the full run tunes the gains with the tuning command)"
    elif gains is None and not tuning_available():
        tuning_note = "the tuning command (planner_controller/tune.py) is not in this checkout"
    executor = concurrent.futures.ThreadPoolExecutor(max_workers=1)  # one at a time: each uses every core
    pending = {kind: executor.submit(tune, kind, folder) for kind in TUNED_KINDS} if (
        gains is None and tuning_note is None) else {}
    later = tuned_studies(plan, tuned)
    tally = Tally("experiments", stream)
    for study in (*studies.values(), *later.values()):
        tally.expect(study)
    if pending:  # the tuned sweeps: the ASR's at every k and at its tuned k, and PD's, each over the grid
        tally.reserve((len(config.e6_k) + 2) * len(config.grid))
    else:
        tally.settle()
    try:
        with Engine(workers) as engine:  # before the bar: a bad --workers is one line and nothing else
            tally.start()
            runner = Runner(engine, tally)
            for study in studies.values():
                runner.add(study)
            while True:
                for kind in [kind for kind, future in pending.items() if future.done()]:
                    tuned[kind] = pending.pop(kind).result()
                    arrived = tuned_studies(plan, {kind: tuned[kind]})
                    for study in arrived.values():
                        tally.expect(study)
                    later.update(arrived)
                    if not pending:
                        tally.settle()
                for study in later.values():
                    studies[study.name] = study
                    runner.add(study)
                later = {}
                if pending:
                    tally.bar.set_postfix_str(f"tuning {', '.join(pending)} ...")
                if not runner.step(RESULT_TIMEOUT_S):
                    if not pending:
                        break
                    concurrent.futures.wait(pending.values(), RESULT_TIMEOUT_S,
                                            concurrent.futures.FIRST_COMPLETED)
                    tally.bar.refresh()
    except EngineInputError as exc:
        raise ExperimentInputError(str(exc)) from None
    finally:
        executor.shutdown(wait=True, cancel_futures=True)
        tally.close()
    outcomes = {name: study.outcomes or [] for name, study in studies.items()}
    print("experiments: reading the runs back, drawing the figures, writing the report", file=stream, flush=True)
    results = collect(plan, outcomes, tuned, tuning_note, workers, time.monotonic() - started)
    # E1-E6's figures are drawn here while E7's runs fly on the workers (this process only waits on them)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as drawing:
        figures = drawing.submit(report_figures.draw, folder, dict(results))
        results["E7"] = run_e7(plan, workers, stream)
        results["figures"] = figures.result()
    e7_figure = folder / report.FIGURES / "e7_conditions.png"
    if conditions.draw(folder, results, e7_figure):
        results["figures"]["E7"] = [{"file": f"{report.FIGURES}/{e7_figure.name}",
                                     "caption": "E7: highest safe v_max, ASR / PD, per condition"}]
    report_path = report.write(folder, results)
    return ExperimentResult(folder, report_path, results, time.monotonic() - started, len(results["errors"]))


# ---- E7, the conditions map (conditions.py), after E1-E6 so that its wall time is its own ------------------


def e7_e4_job(plan: Plan, alpha: float) -> Job:
    """E4's mission flown again with the ASR's alpha replaced."""
    job = plan.mission_job(SURVEILLANCE, "e7")
    return dataclasses.replace(job, name=f"{job.name}-a{alpha:g}",
                               controller=job.controller.changed(ASR, alpha=alpha))


def run_e7(plan: Plan, workers: int, stream: TextIO,
           config: conditions.ConditionsConfig | None = None) -> dict[str, Any]:
    """Fly E7's sweeps and E4 at the thesis-implied alpha on the engine; results.json's "E7".
    `config`: the grid (default: conditions.QUICK for a quick plan, else conditions.FULL)."""
    config = config or (conditions.QUICK if plan.config.quick else conditions.FULL)
    studies = conditions.studies(plan, config, plan.scenario(COMPARISON).controller, COMPARISON)
    if optional_scenario(plan, SURVEILLANCE) is None:
        studies["E7 E4"] = Study("E7 E4", all_at_once([e7_e4_job(plan, config.e4_alpha)]), 1, sequential=False)
    tally = Tally("E7", stream)
    for study in studies.values():
        tally.expect(study)
    tally.settle()
    started = time.monotonic()
    try:
        with Engine(workers) as engine:
            tally.start()
            runner = Runner(engine, tally)
            for study in studies.values():
                runner.add(study)
            while runner.step(RESULT_TIMEOUT_S):
                pass
    finally:
        tally.close()
    found = {name: study.outcomes or [] for name, study in studies.items()}
    e4 = None
    for o in found.pop("E7 E4", []):
        e4 = {"alpha": config.e4_alpha, "name": o.job.name, "error": o.error, "steady": None}
        if o.folder is not None:
            e4["steady"] = _steady(report.RunFolder(o.folder, plan.folder))
            e4["folder"] = report.relative(o.folder / "metrics.json", plan.folder)  # no table links it
    unique = {o.job.key: o for group in found.values() for o in group}
    ran = sum(o.folder is not None for o in unique.values()) + (e4 is not None)
    return conditions.collect(plan.folder, found, config, e4, time.monotonic() - started, ran)


# ---- results.json -----------------------------------------------------------------------------------------


def _row(folder: Path, outcome: Outcome, keys: Iterable[str]) -> dict[str, Any]:
    """A table row: its run's metrics.json (relative link) and the values the table shows from it."""
    if outcome.folder is None:
        return {"run": None, "name": outcome.job.name, "error": outcome.error, "values": {}}
    run = report.RunFolder(outcome.folder, folder)
    return {"run": run.link, "name": outcome.job.name, "values": {key: run.metric(key) for key in keys}}


def _listed_only(row: dict[str, Any]) -> dict[str, Any]:
    """A row that no table shows: its link under "folder" instead of "run"."""
    return {("folder" if key == "run" else key): value for key, value in row.items()}


def _sweep(folder: Path, outcomes: list[Outcome], keys: Iterable[str], shown: bool) -> dict[str, Any]:
    """A sweep's answer: the highest safe speed (`report.max_safe_speed`), its run and the next grid step's;
    every run of the sweep, as table rows if `shown`."""
    speeds = [o.job.v_max for o in outcomes]
    runs = [{**_row(folder, o, report.E1_RUN_KEYS), "safe": o.safe} for o in outcomes]
    best = report.max_safe_speed(speeds, [o.safe for o in outcomes])
    at = speeds.index(best) if best is not None else -1
    boundary = _row(folder, outcomes[at], keys) if best is not None else None
    following = outcomes[at + 1] if at + 1 < len(outcomes) else None
    return {"max_safe_v_max": best, "boundary": boundary,
            "next": _row(folder, following, report.NEXT_KEYS) if following else None,
            "end_of_grid": following is None and best is not None,
            "runs": [row if shown else _listed_only(row) for row in runs]}


def _steady(run: report.RunFolder) -> dict[str, Any]:
    """The steady error after turns of a run (`report.steady_error`), with its law's predicted steady lag
    (`Law.steady_lag`: the ASR's; None for a law without one)."""
    v_max = run.metric("v_max")
    found = report.steady_error(run.trace(), report.MOVING_FRACTION * DEFAULT_GAINS.exit_ratio * v_max)
    lag = None
    if found["median_speed"] is not None:
        law = law_class(run.metric("controller")).build(run.metric("interface"))
        lag = law.steady_lag(found["median_speed"])
    return {**found, "predicted_lag_m": lag}


def collect(plan: Plan, outcomes: Mapping[str, list[Outcome]], tuned: Mapping[str, Tuned],
            tuning_note: str | None, workers: int, wall_time: float) -> dict[str, Any]:
    """results.json: every table of the report with, per row, its run's metrics.json and values from it."""
    folder, config = plan.folder, plan.config
    rel = report.relative
    unique = list({o.job.key: o for group in outcomes.values() for o in group}.values())  # each run once
    results: dict[str, Any] = {
        "quick": config.quick, "workers": workers, "link": plan.link, "wall_time_s": wall_time,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()},
        "fmus": {name: rel(path, REPO_ROOT) for name, path in plan.fmus.items()},
        "run_count": sum(o.folder is not None for o in unique),
        "thesis_e1_speeds": {kind: list(v) for kind, v in THESIS_E1_SPEEDS.items()},
        "thesis_e1_error_speeds": list(THESIS_E1_ERROR_SPEEDS), "thesis_steady_error": THESIS_STEADY_ERROR,
    }
    shape = report.route_shape(plan.scenario(COMPARISON).route)
    e1 = {"route": rel(COMPARISON, REPO_ROOT), "route_shape": shape, "grid": list(config.grid), "sweeps": {}}
    for kind in THESIS_LAWS:
        e1["sweeps"][kind] = {"thesis_max_safe_v_max": THESIS_MAX_SAFE[kind],
                              **_sweep(folder, outcomes[f"E1 {kind}"], report.E1_BOUNDARY_KEYS, shown=True)}
        e1["sweeps"][kind]["tolerant_max_safe_v_max"] = conditions.highest(
            outcomes[f"E1 {kind}"], [conditions.tolerably_safe(o) for o in outcomes[f"E1 {kind}"]])
    results["E1"] = e1

    e2_rows = []
    for o in outcomes["E2"]:
        row = _row(folder, o, report.E2_KEYS)
        row["route"] = o.job.scenario.stem
        if o.folder is not None:
            run = report.RunFolder(o.folder, folder)
            row["interface"] = {"alpha": run.metric("interface.alpha"), "k": run.metric("interface.k")}
            row["steady"] = _steady(run)
        e2_rows.append(row)
    results["E2"] = {"speeds": list(config.e2_speeds), "routes": list(config.routes), "rows": e2_rows}

    path, why = e3_source(plan)
    results["E3"] = {"scenario": rel(path, REPO_ROOT), "mission": path == NARROW_MISSION,
                     "not_mission_because": why,
                     "v_max": E3_SPEED, "rows": [_row(folder, o, report.E3_KEYS) for o in outcomes["E3"]]}

    for name, scenario_path in (("E4", SURVEILLANCE), ("E5", FINE_AREA)):
        why = optional_scenario(plan, scenario_path)
        entry: dict[str, Any] = {"scenario": rel(scenario_path, REPO_ROOT), "skipped": why}
        if why is None:
            (o,) = outcomes[name]
            entry["row"] = _row(folder, o, report.MISSION_KEYS)
            if o.folder is not None:
                run = report.RunFolder(o.folder, folder)
                entry["events"] = rel(o.folder / "events.jsonl", folder)
                entry["local_requests_served"] = run.metric("local_requests_served")
                entry["visits"] = run.metric("visits")
                entry["mode_switches"] = [e for e in run.events() if e["event"] == "mode_switch"]
                entry["steady"] = _steady(run)
        results[name] = entry

    sweeps = []
    for name, group in outcomes.items():
        if not name.startswith("E6 ") or name == "E6 double integrator" or not group:
            continue
        controller = group[0].job.controller
        time_scale = "k" in law_class(controller.kind).parameters()  # the ASR's k, which the E6 sweeps vary
        entry = {"study": name, "gains": "tuned" if "tuned" in name else "defaults", "kind": controller.kind,
                 "k": controller.params["k"] if time_scale else None,
                 **_sweep(folder, group, report.E6_KEYS[controller.kind], shown=False)}
        sweeps.append(entry)
    di_groups: dict[tuple[float, float], list[Outcome]] = {}
    for o in outcomes["E6 double integrator"]:
        di_groups.setdefault((o.job.controller.params["k"], o.job.v_max), []).append(o)
    di_rows = []
    for (k, v), group in sorted(di_groups.items()):
        rows = [{**_row(folder, o, report.DI_KEYS), "route": o.job.scenario.stem} for o in group]
        worst = max((r for r in rows if r["run"] and report.bound_ratio(r) is not None), default=None,
                    key=report.bound_ratio)
        di_rows.append({"k": k, "v_max": v, "worst": worst,
                        "max_ratio": report.bound_ratio(worst) if worst else None,
                        "runs": [_listed_only(r) for r in rows]})
    results["E6"] = {
        "route": rel(COMPARISON, REPO_ROOT), "k": list(config.e6_k), "grid": list(config.grid),
        "u_max": plan.scenario(COMPARISON).controller.params["u_max"],
        "tuning": {"objective": TUNE_OBJECTIVE, "note": tuning_note,
                   **{kind: _tuned(t, folder) for kind, t in tuned.items()}},
        "sweeps": sweeps, "pd_table_1": results["E1"]["sweeps"][PD]["max_safe_v_max"],
        "double_integrator": {"speeds": list(config.di_speeds), "k": list(config.di_k), "rows": di_rows},
    }
    results["errors"] = [{**_row(folder, o, report.FAILURE_KEYS), "error": o.error or o.fault}
                         for o in unique if o.error is not None or o.fault is not None]
    return results


def _tuned(t: Tuned, folder: Path) -> dict[str, Any]:
    """What results.json says of a tuned controller; a gains file given from outside keeps its full path."""
    spec = dict(t.controller.params) if t.controller is not None else None
    inside = t.gains is not None and t.gains.resolve().is_relative_to(folder.resolve())
    return {"gains_file": (report.relative(t.gains, folder) if inside else str(t.gains)) if t.gains else None,
            "log": report.relative(t.log, folder) if t.log else None,
            "controller": spec, "wall_time_s": t.wall_time_s, "error": t.error}


def summary(result: ExperimentResult) -> str:
    """The lines the command prints: where the report is, the headline numbers, the wall time."""
    r = result.results
    lines = [f"report: {result.report}"]
    for kind, sweep in r["E1"]["sweeps"].items():
        lines.append(f"  E1 {kind}: highest safe v_max {report.speed(sweep['max_safe_v_max'])} m/s "
                     f"(thesis {sweep['thesis_max_safe_v_max']} m/s)")
    for s in r["E6"]["sweeps"]:
        if s["k"] is not None:
            best = report.speed(s["max_safe_v_max"])
            lines.append(f"  E6 asr {s['gains']} k={s['k']:.4g}: highest safe v_max {best} m/s")
    di = r["E6"]["double_integrator"]["rows"]
    ratios = [row["max_ratio"] for row in di if row["max_ratio"] is not None]
    if ratios:
        lines.append(f"  E6 double integrator: max error / bound {max(ratios):.3f}")
    if result.errors:
        lines.append(f"  {result.errors} run(s) failed (an error or a plant fault): see 'Runs that failed'")
    e7 = r.get("E7")
    lines.append(f"  E1-E6: {r['run_count']} runs in {r['wall_time_s']:.1f} s of wall time")
    if e7:
        lines.append(f"  E7: {e7['run_count']} runs in {e7['wall_time_s']:.1f} s of wall time")
        for verdict in conditions.verdicts(r):
            lines.append(f"  {verdict[1]}: {verdict[0]}")
    lines.append(f"wall time: {result.wall_time_s:.1f} s")
    return "\n".join(lines)



def main(args: Any) -> int:
    """`python -m planner_controller experiments [--quick] [--out DIR] [--workers N] [--link inproc|udp]`
    (cli.py's exit codes: 0 every run flew, 1 some run failed, 2 a bad argument, 3 a worker died, 130 the user
    interrupted)."""
    try:
        result = run_experiments(args.out, QUICK if args.quick else FULL, args.workers, link=args.link)
    except ExperimentInputError as exc:
        print(str(exc), file=sys.stderr)
        return 2
    except WorkerDied as exc:
        print(f"experiments: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("experiments: interrupted by the user", file=sys.stderr)
        return 130
    print(summary(result))
    return 1 if result.errors else 0
