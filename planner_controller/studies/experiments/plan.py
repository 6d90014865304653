"""Which runs the experiments make: the configuration (`FULL`, `QUICK`), the scenario files, and `Plan`, which
turns a scenario, a speed and a controller into a `batch.Job`."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from planner_controller.control.vector_field import DEFAULT_GAINS
from planner_controller.scenario import REPO_ROOT, ControllerSpec, Scenario, ScenarioError, load
from planner_controller.studies.batch import Job, Outcome, Study, all_at_once
from planner_controller.studies.engine import BATCH_LINK
from planner_controller.studies.experiments.tuning import Tuned
from planner_controller.studies.report import ASR

SCENARIOS = REPO_ROOT / "scenarios"
ROUTES_DIR = SCENARIOS / "routes"
COMPARISON = ROUTES_DIR / "comparison.toml"
NARROW_MISSION = SCENARIOS / "narrow_passage.toml"
NARROW_ROUTE = SCENARIOS / "narrow_passage_route.toml"
SURVEILLANCE = SCENARIOS / "surveillance.toml"
FINE_AREA = SCENARIOS / "fine_area.toml"

GRID = tuple(round(0.1 * n, 1) for n in range(2, 31))  # m/s, v_max of Sigma_k: 0.2, 0.3, ..., 3.0
MARGIN_S = 15.0  # s added to a route's expected flight time for its time limit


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


class Plan:
    """Builds the jobs of every experiment, and knows their scenarios."""

    def __init__(self, folder: Path, config: ExperimentConfig, fmus: Mapping[str, Path], link: str = BATCH_LINK,
                 run_figures: bool = False, experiments: Iterable[str] | None = None):
        self.folder = folder
        self.experiments = None if experiments is None else frozenset(experiments)  # names flown; None: every one
        self.config = config
        self.fmus = fmus
        self.link = link  # engine.LINKS: how every job reaches its plant
        self.run_figures = run_figures  # the runs that show a figure of the thesis write their own PNGs too
        self._loaded: dict[Path, Scenario] = {}

    def scenario(self, path: Path) -> Scenario:
        """A scenario file, loaded once."""
        if path not in self._loaded:
            self._loaded[path] = load(path)
        return self._loaded[path]

    def route_job(self, path: Path, v_max: float, controller: ControllerSpec, out: str, tag: str = "",
                  fmu: str = "quadrotor", figures: bool = False) -> Job:
        """A fixed route at v_max, with a time limit of its expected flight time plus MARGIN_S. Its name gives
        the interface's time scale k, which the E6 sweeps vary (the section's k, whatever the kind); `figures`:
        the run writes its own PNGs, if the plan's `run_figures` says so."""
        s = self.scenario(path)
        flight = len(s.route) * s.environment.cell_size / (DEFAULT_GAINS.exit_ratio * v_max)
        name = f"{s.name}-{controller.kind}{tag}-v{v_max:g}-k{controller.params['k']:g}"
        return Job(path, name, self.folder / out, self.fmus[fmu], v_max, controller,
                   round(flight + MARGIN_S, 3), figures and self.run_figures, flight, self.link)

    def mission_job(self, path: Path, out: str, kind: str | None = None, v_max: float | None = None) -> Job:
        """A scenario flown as its file says, except for the controller kind, v_max and the quick cap; it writes
        its own PNGs if the plan's `run_figures` says so."""
        s = self.scenario(path)
        controller = s.controller.changed(kind)
        speed = v_max or s.vehicle.v_max
        cap = self.config.mission_duration
        duration = s.run.duration if cap is None else min(cap, s.run.duration)
        return Job(path, f"{s.name}-{controller.kind}-v{speed:g}", self.folder / out, self.fmus["quadrotor"],
                   speed, controller, duration, self.run_figures, duration, self.link)

    def asr(self, path: Path, **changes: Any) -> ControllerSpec:
        """The scenario's controller section as the ASR interface, with `changes` (e.g. k)."""
        return self.scenario(path).controller.changed(ASR, **changes)

    def sweep(self, controller: ControllerSpec, out: str, tag: str = "",
              figures: Iterable[float] = ()) -> list[Job]:
        """The comparison route at every grid speed; the runs at `figures` speeds write their own PNGs (with the
        plan's `run_figures`)."""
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


def mission_studies(plan: Plan, name: str, path: Path, out: str) -> dict[str, Study]:
    """A mission flown as its scenario says (E4, E5); none when it cannot be flown (`optional_scenario`)."""
    if optional_scenario(plan, path):
        return {}
    jobs = (plan.mission_job(path, out),)
    return {name: Study(name, all_at_once(jobs), sequential=False, possible=jobs)}


@dataclass(frozen=True)
class Collected:
    """What an experiment's `collect` reads: the plan, the outcomes of the runs, what came before it."""

    plan: Plan
    outcomes: Mapping[str, list[Outcome]]  # study name -> its outcomes (ascending speed for a sweep)
    done: Mapping[str, Any]  # experiment name -> its record, of the experiments collected before
    tuned: Mapping[str, Tuned]  # controller kind -> the tuned gains (E6)
    tuning_note: str | None  # why there are no tuned gains, when there are none
    wall_time_s: float  # s, of this phase's runs
