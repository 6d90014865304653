"""E7, the conditions map: where does the thesis's "ASR 1.4 m/s against PD 0.9 m/s" hold?

The thesis states neither the interface's alpha, nor u_max, nor its plant's lag (MATH.md, "Interface of the
approximate simulation relation"). E7 sweeps v_max on the comparison route for the ASR interface and the PD
baseline over a grid of them, on the quadrotor FMU:

- alpha: 1 (our default) and 0.185, the value the thesis's "about 0.15 m" steady error implies at E4's leg
  speed (alpha = l / (2 |v| - l), l = 0.15 m, |v| = 0.48 m/s);
- u_max: 4 m/s^2 (ours) and the value the paper's sufficient condition
  k (v_max / 2)(1 + |1 - 1/alpha| + 2/sqrt(alpha)) <= u_max needs at alpha = 0.185 and the thesis's 1.4 m/s;
- the plant's command path: ideal, a first-order lag of 0.1, 0.2, 0.3 s on the acceleration command, or a
  transport delay of 0.1, 0.2, 0.3 s (the FMU's command_lag and command_delay, which model the thesis's
  Simulink-over-UDP loop);
- wind: none, or moderate (plant_fmu/configurations.py: 3 m/s mean wind with MIL-F-8785C turbulence).

Each sweep goes up the speed grid until a run fails or leaves its cells by more than TOLERANCE_M, so it gives
two answers: the strict highest safe v_max (never outside the cells on any 5 ms tick, as E1) and the tolerant
one (never more than 5 cm outside: the thesis judged by eye from its plots, where 5 cm on a 1 m cell is a
line's width). The verdicts at the top of the report come from these results (`verdicts`).

The runs are `batch.Job`s (one scenario file per plant condition, written into the experiments folder) fed to
the engine (batch.Runner) in the same pool as E1-E6's (or after them with `--schedule phased`); E7 is
collected after E1-E6. E7 also takes E4's mission at the thesis-implied alpha: the same run as E4's when E4
flies that alpha, which is then flown once for both. Likewise the ideal, windless sweeps at E1's alpha and
u_max: their scenario file says what the comparison route's says, so their runs are E1's (batch.Job.key), and
their rows link E1's run folders.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from planner_controller.control.interface import sufficient_bound
from planner_controller.exits import ExitStatus
from planner_controller.flight.figure_style import file_figure
from planner_controller.studies import report
from planner_controller.studies.batch import Job, Outcome, Steps, Study, all_at_once
from planner_controller.studies.experiments.e1 import E1
from planner_controller.studies.experiments.e2 import E2
from planner_controller.studies.experiments.e3 import E3, by_kind
from planner_controller.studies.experiments.e4 import E4
from planner_controller.studies.experiments.e5 import E5, modes
from planner_controller.studies.experiments.plan import COMPARISON, SURVEILLANCE, Collected, Plan, optional_scenario
from planner_controller.studies.experiments.records import Steady, excursion, highest, steady, tolerably_safe
from planner_controller.studies.report import ASR, PD
from plant_fmu.configurations import MODERATE_WIND

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E7"
PHASE = 2  # collected after E1-E6 (flown after them with --schedule phased)
E4_STUDY = "E7 E4"

TOLERANCE_M = report.TOLERANCE_M  # m outside the assigned cells that the tolerant criterion allows
THESIS_ALPHA = 0.185  # 1, from the thesis's 0.15 m steady error at 0.48 m/s (MATH.md)
THESIS_SPEEDS = {ASR: 1.4, PD: 0.9}  # m/s, thesis section 6.2
THESIS_U_MAX = round(sufficient_bound(THESIS_ALPHA, 1.0, THESIS_SPEEDS[ASR]), 1)  # m/s^2, 7.0
STEADY_MATCH_M = 0.03  # m: a steady error within this of the thesis's 0.15 m reproduces it
RETRIES = 2  # times a faulted run is flown again
RETRY_STEP_S = 1e-3  # s added to a retried run's time limit


@dataclass(frozen=True)
class PlantCondition:
    """One setting of the FMU's command path and wind."""

    name: str  # as the report shows it
    kind: str  # "ideal", "lag" or "delay"
    seconds: float  # s, the lag's time constant or the delay (0 for ideal)
    wind: bool  # moderate wind on

    def parameters(self) -> dict[str, float]:
        """The FMU parameter overrides of this condition."""
        values = dict(MODERATE_WIND) if self.wind else {}
        if self.kind == "lag":
            values["command_lag"] = self.seconds
        elif self.kind == "delay":
            values["command_delay"] = self.seconds
        return values


def plant_conditions(path: Iterable[tuple[str, float]], winds: Iterable[bool]) -> tuple[PlantCondition, ...]:
    """Every (command path, wind) pair, named."""
    out = []
    for wind in winds:
        for kind, seconds in path:
            label = "ideal" if kind == "ideal" else f"{kind} {seconds:g} s"
            out.append(PlantCondition(f"{label}, {'moderate wind' if wind else 'no wind'}", kind, seconds, wind))
    return tuple(out)


@dataclass(frozen=True)
class ConditionsConfig:
    """The E7 grid."""

    alphas: tuple[float, ...]  # 1, the ASR's alpha values
    u_maxes: tuple[float, ...]  # m/s^2
    plants: tuple[PlantCondition, ...]
    grid: tuple[float, ...]  # m/s, ascending sweep speeds
    e4_alpha: float  # 1, E4 flown again at this alpha

    def __post_init__(self) -> None:
        for name in ("alphas", "u_maxes", "plants", "grid"):
            if not getattr(self, name):
                raise ValueError(f"conditions config: {name} must not be empty")
        if any(b <= a for a, b in zip(self.grid, self.grid[1:], strict=False)):
            raise ValueError(f"conditions config: grid must be strictly ascending, found {self.grid}")


# m/s: E1's 0.1 m/s steps where the answers fall (0.6 ... 2.0), coarser below and above, to spare runs
GRID = (0.2, 0.4, *(round(0.1 * n, 1) for n in range(6, 21)), 2.2, 2.5, 3.0)
PATHS = (("ideal", 0.0), ("lag", 0.1), ("lag", 0.2), ("lag", 0.3), ("delay", 0.1), ("delay", 0.2), ("delay", 0.3))
FULL = ConditionsConfig(alphas=(1.0, THESIS_ALPHA), u_maxes=(4.0, THESIS_U_MAX),
                        plants=plant_conditions(PATHS, (False, True)),
                        grid=GRID, e4_alpha=THESIS_ALPHA)
QUICK = ConditionsConfig(alphas=(THESIS_ALPHA,), u_maxes=(THESIS_U_MAX,),
                         plants=(*plant_conditions((("ideal", 0.0), ("delay", 0.3)), (False,)),
                                 *plant_conditions((("ideal", 0.0),), (True,))),
                         grid=(0.9, 1.5), e4_alpha=THESIS_ALPHA)


def faulted(outcome: Outcome) -> bool:
    """The run says nothing about safety: it raised, or its plant failed or stopped answering."""
    return outcome.error is not None or outcome.fault is not None or outcome.status in (
        ExitStatus.PLANT_LOST.value, ExitStatus.PLANT_ERROR.value)


def until_beyond_tolerance(jobs: Iterable[Job], tolerance: float = TOLERANCE_M) -> Steps:
    """A sweep in ascending speed that stops at its first run that is unsafe even with the tolerance (it
    decides both the strict and the tolerant highest safe speed).

    A run that faulted (a plant that stopped answering on a loaded machine) is flown again, up to RETRIES
    times, each with its time limit RETRY_STEP_S longer: the scheduler flies each distinct run once, and a
    lockstep run that reaches its goal is the same run whatever its time limit.
    """
    outcomes: list[Outcome] = []
    for job in jobs:
        for attempt in range(RETRIES + 1):
            (outcome,) = yield [dataclasses.replace(job, duration=job.duration + attempt * RETRY_STEP_S)]
            if not faulted(outcome):
                break
        outcomes.append(outcome)
        if not tolerably_safe(outcome, tolerance):
            break
    return outcomes


@dataclass(frozen=True)
class Sweep:
    """One E7 sweep: a controller on a plant condition."""

    kind: str  # the law's name: the ASR or PD (laws.THESIS_LAWS)
    alpha: float | None  # 1, None for PD
    u_max: float  # m/s^2
    plant: PlantCondition

    @property
    def name(self) -> str:
        gains = f"alpha={self.alpha:g} " if self.alpha is not None else ""
        return f"E7 {self.kind} {gains}u_max={self.u_max:g} {self.plant.name}"


def scenario_file(base: Path, plant: PlantCondition, folder: Path) -> Path:
    """The base scenario with the plant condition's parameters in a [plant] section, in folder."""
    text = base.read_text()
    if "[plant]" in text:
        raise ValueError(f"{base}: E7 adds its own [plant] section, the file must not have one")
    params = plant.parameters()
    body = ", ".join(f"{key} = {json.dumps(value)}" for key, value in params.items())
    slug = plant.name.replace(", ", "-").replace(" ", "").replace(".", "p")
    path = folder / f"{base.stem}-{slug}.toml"
    path.write_text(text + (f"\n# E7: {plant.name}\n[plant]\nparameters = {{{body}}}\n" if params else ""))
    return path


def sweeps(config: ConditionsConfig) -> list[Sweep]:
    """Every sweep of the grid: the ASR at each alpha, PD (alpha does not enter it)."""
    out = []
    for plant in config.plants:
        for u_max in config.u_maxes:
            out.extend(Sweep(ASR, alpha, u_max, plant) for alpha in config.alphas)
            out.append(Sweep(PD, None, u_max, plant))
    return out


def e4_job(plan: Plan, alpha: float) -> Job:
    """E4's mission with the ASR's alpha replaced (the same run as E4's when E4 flies that alpha already: the
    runner flies it once for both)."""
    job = plan.mission_job(SURVEILLANCE, "e7")
    return dataclasses.replace(job, name=f"{job.name}-a{alpha:g}",
                               controller=job.controller.changed(ASR, alpha=alpha))


def config_of(plan: Plan) -> ConditionsConfig:
    """The E7 grid of a plan: QUICK for a quick plan, else FULL."""
    return QUICK if plan.config.quick else FULL


def studies(plan: Plan, config: ConditionsConfig | None = None) -> dict[str, Study]:
    """E7's sweeps on the comparison route, and E4 at the thesis-implied alpha (`config`: config_of(plan))."""
    config = config or config_of(plan)
    base, route = plan.scenario(COMPARISON).controller, COMPARISON
    folder = plan.folder / "e7-scenarios"
    folder.mkdir(parents=True, exist_ok=True)
    files = {plant: scenario_file(route, plant, folder) for plant in config.plants}
    out = {}
    for sweep in sweeps(config):
        changes: dict[str, Any] = {"u_max": sweep.u_max}
        if sweep.alpha is not None:
            changes["alpha"] = sweep.alpha
        controller = base.changed(sweep.kind, **changes)
        tag = f"-u{sweep.u_max:g}-{files[sweep.plant].stem.split('-', 1)[1]}"
        if sweep.alpha is not None:
            tag = f"-a{sweep.alpha:g}{tag}"
        jobs = [plan.route_job(files[sweep.plant], v, controller, "e7", tag) for v in config.grid]
        out[sweep.name] = Study(sweep.name, until_beyond_tolerance(jobs), sequential=True,
                                possible=tuple(jobs))  # a retry (a new time limit) is beyond `possible`, uncounted
    if optional_scenario(plan, SURVEILLANCE) is None:
        job = e4_job(plan, config.e4_alpha)
        out[E4_STUDY] = Study(E4_STUDY, all_at_once([job]), sequential=False, possible=(job,))
    return out


# ---- results ----------------------------------------------------------------------------------------------


MASS_KG = 4.0  # kg, the quadrotor FMU's mass (Corke), for the wind's disturbance acceleration


def wind_d_max(peak_speed: float, wind: Mapping[str, float] = MODERATE_WIND) -> float:
    """An estimate of max |d| (m/s^2) under `wind`: the drag (c/m) |w - v|^2 with |w| at the mean plus three
    turbulence standard deviations and |v| at the run's peak speed (m/s). Turbulence is Gaussian, so this
    is a 3-sigma value, not a hard bound."""
    mean = math.sqrt(sum(wind[f"wind_{a}"] ** 2 for a in "xyz"))
    sigma = math.sqrt(sum(wind[f"turb_sigma_{a}"] ** 2 for a in "xyz"))
    return wind["drag_coefficient"] / MASS_KG * (mean + 3.0 * sigma + peak_speed) ** 2


@dataclass(frozen=True)
class Run:
    """What E7 keeps of a run; for the ASR in wind, its error against the bound with the disturbance term."""

    v_max: float  # m/s
    status: str
    excursion_m: float | None  # m outside the assigned cells
    safe: bool
    name: str
    folder: str | None  # its metrics.json, relative to the experiments folder
    max_error_m: float | None = None  # m, in wind (ASR)
    d_max: float | None = None  # m/s^2, `wind_d_max` at the run's peak speed
    bound_m: float | None = None  # m, 2 v_max / k
    disturbed_bound_m: float | None = None  # m, with the disturbance term (interface.py)


@dataclass(frozen=True)
class ConditionSweep:
    """One sweep's condition, its strict and tolerant highest safe v_max, and its runs."""

    kind: str  # controller kind
    alpha: float | None  # 1, None for PD
    u_max: float  # m/s^2
    plant: str  # the plant condition's name
    path: str  # "ideal", "lag" or "delay"
    seconds: float  # s
    wind: bool
    strict: float | None  # m/s
    tolerant: float | None  # m/s
    end_of_grid: bool
    faulted: bool  # the sweep ended on a run whose plant failed RETRIES + 1 times
    runs: tuple[Run, ...]


@dataclass(frozen=True)
class Margin:
    asr: float | None  # m/s
    pd: float | None  # m/s
    asr_ahead: bool


@dataclass(frozen=True)
class Pair:
    """An ASR sweep beside the PD sweep of the same u_max and plant."""

    alpha: float  # 1
    u_max: float  # m/s^2
    plant: str
    wind: bool
    faulted: Mapping[str, bool]  # controller kind -> its sweep faulted
    strict: Margin
    tolerant: Margin


@dataclass(frozen=True)
class Closest(Pair):
    """The pair nearest the thesis's (1.4, 0.9) m/s under one criterion, and those as near."""

    criterion: str  # "strict" or "tolerant"
    distance: float  # m/s, the sum of the two distances
    exact: bool
    also: tuple[Pair, ...]


@dataclass(frozen=True)
class E4Again:
    """E4's mission flown at the thesis-implied alpha."""

    alpha: float  # 1
    name: str
    error: str | None
    steady: Steady | None
    folder: str | None = None  # its metrics.json (no table links it)


@dataclass(frozen=True)
class E7:
    tolerance_m: float  # m
    thesis_alpha: float  # 1
    thesis_u_max: float  # m/s^2
    alphas: tuple[float, ...]
    u_maxes: tuple[float, ...]  # m/s^2
    grid: tuple[float, ...]  # m/s
    plants: tuple[str, ...]
    sweeps: tuple[ConditionSweep, ...]
    pairs: tuple[Pair, ...]
    closest: Mapping[str, Closest | None]  # criterion -> the closest pair
    e4: E4Again | None
    wall_time_s: float  # s, from the start of its pool (the command's, unless --schedule phased) to its last run
    run_count: int


def run_entry(folder: Path, o: Outcome, wind: bool) -> Run:
    """What E7 keeps of a run; in wind, for a law with a tracking bound (the ASR), its error against the
    bound with the disturbance term."""
    entry = Run(o.job.v_max, o.status, excursion(o), o.safe, o.job.name,
                report.relative(o.folder / "metrics.json", folder) if o.folder else None)
    law = o.job.controller.law()
    if o.folder is None or not wind or law.tracking_bound(o.job.v_max) is None:
        return entry
    run = report.RunFolder(o.folder, folder)
    trace = run.trace()
    peak = float(max(np.linalg.norm(np.column_stack([trace[f"rdot_{a}"] for a in "xyz"]), axis=1), default=0.0))
    d_max = wind_d_max(peak)
    return dataclasses.replace(entry, max_error_m=run.metric("max_tracking_error_m"), d_max=d_max,
                               bound_m=law.tracking_bound(o.job.v_max),
                               disturbed_bound_m=law.disturbed_tracking_bound(o.job.v_max, d_max))


def collect_sweeps(folder: Path, found: Mapping[str, list[Outcome]], config: ConditionsConfig
                   ) -> tuple[ConditionSweep, ...]:
    """One entry per sweep: its condition, the strict and tolerant highest safe v_max, the runs."""
    rows = []
    for sweep in sweeps(config):
        outcomes = found.get(sweep.name) or []
        rows.append(ConditionSweep(
            sweep.kind, sweep.alpha, sweep.u_max, sweep.plant.name, sweep.plant.kind, sweep.plant.seconds,
            sweep.plant.wind, highest(outcomes, [o.safe for o in outcomes]),
            highest(outcomes, [tolerably_safe(o) for o in outcomes]),
            bool(outcomes) and tolerably_safe(outcomes[-1]), bool(outcomes) and faulted(outcomes[-1]),
            tuple(run_entry(folder, o, sweep.plant.wind) for o in outcomes)))
    return tuple(rows)


def pairs(rows: Sequence[ConditionSweep]) -> tuple[Pair, ...]:
    """Each ASR sweep beside the PD sweep of the same u_max and plant: the ASR's margin over PD."""
    pd = {(r.u_max, r.plant): r for r in rows if r.kind == PD}
    out = []
    for r in rows:
        other = pd.get((r.u_max, r.plant))
        if r.kind != ASR or other is None:
            continue
        margins = {}
        for criterion in ("strict", "tolerant"):
            asr, base = getattr(r, criterion), getattr(other, criterion)
            margins[criterion] = Margin(asr, base, asr is not None and (base is None or asr > base + 1e-9))
        out.append(Pair(r.alpha, r.u_max, r.plant, r.wind, {ASR: r.faulted, PD: other.faulted}, **margins))
    return tuple(out)


def closest_to_thesis(entries: Sequence[Pair], criterion: str) -> Closest | None:
    """The condition whose (ASR, PD) is nearest the thesis's (1.4, 0.9) m/s (sum of the two distances)."""
    def distance(e: Pair) -> float:
        c = getattr(e, criterion)
        if c.asr is None or c.pd is None:
            return math.inf
        return abs(c.asr - THESIS_SPEEDS[ASR]) + abs(c.pd - THESIS_SPEEDS[PD])

    best = min(entries, key=distance, default=None)
    if best is None or not math.isfinite(distance(best)):
        return None
    ties = tuple(e for e in entries if abs(distance(e) - distance(best)) < 1e-9 and e is not best)
    fields = {f.name: getattr(best, f.name) for f in dataclasses.fields(Pair)}
    return Closest(**fields, criterion=criterion, distance=distance(best), exact=distance(best) < 1e-9,
                   also=ties)


def collect(c: Collected) -> E7:
    config = config_of(c.plan)
    found = dict(c.outcomes)
    e4 = None
    for o in found.pop(E4_STUDY, []):
        folder = report.relative(o.folder / "metrics.json", c.plan.folder) if o.folder is not None else None
        e4 = E4Again(config.e4_alpha, o.job.name, o.error,
                     steady(report.RunFolder(o.folder, c.plan.folder)) if o.folder is not None else None, folder)
    unique = {o.job.key: o for group in found.values() for o in group}
    ran = sum(o.folder is not None for o in unique.values()) + (e4 is not None)
    rows = collect_sweeps(c.plan.folder, found, config)
    entries = pairs(rows)
    return E7(TOLERANCE_M, THESIS_ALPHA, THESIS_U_MAX, config.alphas, config.u_maxes, config.grid,
              tuple(p.name for p in config.plants), rows, entries,
              {k: closest_to_thesis(entries, k) for k in ("strict", "tolerant")}, e4, c.wall_time_s, ran)


def summary(r: Any) -> list[list[str]]:
    return []


def findings(r: Any) -> list[str]:
    return []


# ---- the verdicts -----------------------------------------------------------------------------------------

REPRODUCED = "reproduced"
UNDER_CONDITIONS = "reproduced under stated conditions"
NOT_REPRODUCED = "not reproduced"
NOT_RUN = "not run"


def _label(criterion: str) -> str:
    return "5 cm" if criterion == "tolerant" else "strict"


def _condition_text(e: Pair) -> str:
    return f"α = {e.alpha:g}, u_max = {e.u_max:g} m/s², {e.plant}"


def defaults_text(r: Any) -> str:
    """Our defaults, as the E2 runs (flown with them) record them: "α = 0.185, k = 1"."""
    e2 = r.get(E2)
    flown = [x.interface for x in e2.rows if x.interface] if e2 else []
    return f"α = {flown[0].alpha:g}, k = {flown[0].k:g}" if flown else "our defaults"


def _ordering_verdict(r: Any) -> tuple[str, str]:
    e1 = r.of(E1).sweeps
    asr, pd = e1[ASR].max_safe_v_max, e1[PD].max_safe_v_max
    if asr is not None and (pd is None or asr > pd):
        return REPRODUCED, (f"E1 ({defaults_text(r)}) gives ASR {report.speed(asr)} m/s against PD "
                            f"{report.speed(pd)} m/s")
    e7 = r.get(E7)
    ahead = {c: [e for e in e7.pairs if getattr(e, c).asr_ahead] for c in ("strict", "tolerant")} if e7 else {}
    if e7 and (ahead["strict"] or ahead["tolerant"]):
        criterion = "strict" if ahead["strict"] else "tolerant"
        listed = ahead[criterion]
        shown = "; ".join(f"{_condition_text(e)} (ASR {report.speed(getattr(e, criterion).asr)}, PD "
                          f"{report.speed(getattr(e, criterion).pd)})" for e in listed[:4])
        more = f", and {len(listed) - 4} more" if len(listed) > 4 else ""
        return UNDER_CONDITIONS, (f"E1 ({defaults_text(r)}) gives ASR {report.speed(asr)} against PD "
                                  f"{report.speed(pd)} m/s; the ASR is ahead ({_label(criterion)} criterion) in "
                                  f"{len(listed)} of {len(e7.pairs)} E7 conditions: {shown}{more}")
    why = f"; in none of E7's {len(e7.pairs)} conditions either" if e7 else ""
    return NOT_REPRODUCED, (f"E1 ({defaults_text(r)}) gives ASR {report.speed(asr)} against PD "
                            f"{report.speed(pd)} m/s{why}")


def _speeds_verdict(r: Any) -> tuple[str, str]:
    e1 = r.of(E1).sweeps
    asr, pd = e1[ASR].max_safe_v_max, e1[PD].max_safe_v_max
    if (asr, pd) == (THESIS_SPEEDS[ASR], THESIS_SPEEDS[PD]):
        return REPRODUCED, "E1 gives exactly 1.4 and 0.9 m/s"
    e7 = r.get(E7)
    best = e7.closest if e7 else {}
    exact = [best[c] for c in ("strict", "tolerant") if best.get(c) and best[c].exact]
    if exact:
        e = exact[0]
        return UNDER_CONDITIONS, f"exactly 1.4 and 0.9 m/s ({_label(e.criterion)} criterion) at {_condition_text(e)}"
    near = [best[c] for c in ("strict", "tolerant") if best.get(c)]
    if not e7:
        return NOT_REPRODUCED, f"E1 gives ASR {report.speed(asr)} and PD {report.speed(pd)} m/s"
    if not near:
        return NOT_REPRODUCED, "no E7 condition gave both speeds"
    e = min(near, key=lambda x: x.distance)
    c = getattr(e, e.criterion)
    also = f" (and {len(e.also)} more as close)" if e.also else ""
    return NOT_REPRODUCED, (f"no condition gives both; the closest is ASR {report.speed(c.asr)} and PD "
                            f"{report.speed(c.pd)} m/s ({_label(e.criterion)} criterion) at "
                            f"{_condition_text(e)}{also}")


def _steady_verdict(r: Any) -> tuple[str, str]:
    thesis = r.thesis_steady_error
    e4, e7 = r.get(E4), r.get(E7)
    ours = e4.steady.median_m if e4 and e4.steady else None
    at = e7.e4.steady if e7 and e7.e4 else None
    if ours is not None and abs(ours - thesis) <= STEADY_MATCH_M:
        return REPRODUCED, f"E4 ({defaults_text(r)}): {ours:.3f} m against about {thesis:g} m"
    alpha = e7.thesis_alpha if e7 else None
    if at is not None and at.median_m is not None and abs(at.median_m - thesis) <= STEADY_MATCH_M:
        return UNDER_CONDITIONS, (f"{at.median_m:.3f} m at α = {alpha:g} (E4, {defaults_text(r)}: "
                                  f"{report.fmt(ours)} m), against about {thesis:g} m")
    shown = f"; at α = {alpha:g}: {report.fmt(at.median_m)} m" if at else ""
    return NOT_REPRODUCED, f"E4 ({defaults_text(r)}): {report.fmt(ours)} m{shown}, against about {thesis:g} m"


def _bound_verdict(r: Any) -> tuple[str, str]:
    counted, _ = report.flown(r.of(E2).rows)
    violated = sum(bool(x.values.get("bound_violated")) for x in counted)
    if counted and not violated:
        return REPRODUCED, f"the bound 2 v_max/k held in all {len(counted)} E2 runs"
    return NOT_REPRODUCED, f"violated in {violated} of {len(counted)} E2 runs"


def _e3_verdict(r: Any) -> tuple[str, str]:
    found = by_kind(r.of(E3))
    asr, pd = found.get(ASR, {}), found.get(PD, {})
    if asr.get("completed") and pd.get("collided"):
        return REPRODUCED, "the ASR reaches the goal, PD collides"
    return NOT_REPRODUCED, (f"ASR reaches the goal: {report.fmt(asr.get('completed'))}, PD collides: "
                            f"{report.fmt(pd.get('collided'))}")


def _mission_verdict(r: Any) -> tuple[str, str]:
    e4 = r.of(E4)
    if not e4.flown:
        return NOT_REPRODUCED, f"the mission was not flown ({e4.skipped or 'no run'})"
    v = e4.row.values
    if v.get("mission_consistent") and not v.get("bound_violated"):
        return REPRODUCED, (f"every visit sequence is consistent with the formula ({report.fmt(v.get('cycles'))} "
                            "cycles) and the bound held")
    return NOT_REPRODUCED, (f"consistent: {report.fmt(v.get('mission_consistent'))}, bound violated: "
                            f"{report.fmt(v.get('bound_violated'))}")


def _fine_verdict(r: Any) -> tuple[str, str]:
    e5 = r.of(E5)
    if not e5.flown:
        return NOT_REPRODUCED, f"the fine area was not flown ({e5.skipped or 'no run'})"
    found = modes(e5)
    if "fine_resolution" in found[1:] and found[-1] == "receding_horizon":
        return REPRODUCED, "modes: " + " -> ".join(found)
    return NOT_REPRODUCED, "modes: " + " -> ".join(found)


def verdicts(r: Any) -> list[tuple[str, str, str]]:
    """(claim, verdict, reason) per thesis claim, from the results (experiments.results.Results). Left out by
    `experiments --only`: an experiment a claim needs makes its verdict NOT_RUN; one it also reads (E7, which
    can qualify a verdict, and E2, which states our defaults) leaves it judged without, and its reason says so."""
    found = []
    for claim, needs, reads, verdict in CLAIMS:
        missing = [name for name in needs if r.experiments.get(name) is None]
        if missing:
            found.append((claim, NOT_RUN, f"{' and '.join(missing)} {'was' if len(missing) == 1 else 'were'} not run "
                                          "(--only)"))
            continue
        judged, why = verdict(r)
        unread = [name for name in reads if r.experiments.get(name) is None]
        found.append((claim, judged, f"{why} (judged without {' and '.join(unread)}, not run: --only)" if unread
                      else why))
    return found


CLAIMS: tuple[tuple[str, tuple[str, ...], tuple[str, ...], Callable[[Any], tuple[str, str]]], ...] = (
    # (thesis claim, the experiments its verdict needs, those it also reads where they were run, the verdict):
    # E7 qualifies a verdict with its conditions, E2's runs state our defaults (defaults_text)
    ("The ASR interface stays in its cells at higher speeds than PD (section 6.2)", ("E1",), ("E2", "E7"),
     _ordering_verdict),
    ("ASR safe up to 1.4 m/s, PD up to 0.9 m/s (section 6.2)", ("E1",), ("E7",), _speeds_verdict),
    ("The tracking error stays within 2 v_max/k (figures 40-42)", ("E2",), (), _bound_verdict),
    ("At 0.8 m/s in the narrow passage the ASR gets through, PD collides (figures 35-36)", ("E3",), (),
     _e3_verdict),
    ("The steady error after turns is about 0.15 m (section 6.3)", ("E4",), ("E2", "E7"), _steady_verdict),
    ("The surveillance mission's trajectory satisfies formula 8 (figures 37-39)", ("E4",), (), _mission_verdict),
    ("The vehicle flies through the fine-resolution area and back (figure 43)", ("E5",), (), _fine_verdict),
)


# ---- the report's parts -----------------------------------------------------------------------------------

CRITERIA = f"""\
**Criteria.** *Strict*: the run reached its goal and the vehicle was never outside its assigned cells, on
any 5 ms tick (E1's). *5 cm*: the run reached its goal and the vehicle was never more than {TOLERANCE_M:g} m
outside them (the thesis judged by eye from its plots). A sweep's answer is the highest grid speed at which
the run, and the run at every lower speed, met the criterion. (E6's sweeps stop at their first strictly
unsafe speed, so they have no 5 cm answer.)"""


def render_verdicts(md: report.Markdown, r: Any, run: str) -> None:
    """The verdict per thesis claim, at the top of the report; `run`: the experiments run ("E1-E7")."""
    md.add("## Verdicts", "", f"Per claim of the thesis, from this run's results ({run}):")
    md.table(["thesis claim", "verdict", "why"], verdicts(r))


def _cell(e: Pair | None, criterion: str) -> str:
    if e is None:
        return "n/a"
    c = getattr(e, criterion)
    mark = " (ASR ahead)" if c.asr_ahead else ""
    asr, pd = (("≥ " if e.faulted.get(kind) else "") + report.speed(value)
               for kind, value in ((ASR, c.asr), (PD, c.pd)))
    return f"{asr} / {pd}{mark}"


def render(md: report.Markdown, r: Any) -> None:
    """The E7 section."""
    e7 = r.get(E7)
    if not e7:
        return
    md.add("## E7. Where the thesis's ordering holds: the conditions map", "",
           f"The comparison route, ASR against PD, over α ∈ {{{', '.join(f'{a:g}' for a in e7.alphas)}}}, "
           f"u_max ∈ {{{', '.join(f'{u:g}' for u in e7.u_maxes)}}} m/s² ({e7.thesis_u_max:g} is what the "
           f"paper's sufficient condition needs at α = {e7.thesis_alpha:g} and 1.4 m/s), and "
           f"{len(e7.plants)} plant conditions (command lag or delay, wind); v_max on "
           f"{e7.grid[0]:g} ... {e7.grid[-1]:g} m/s. {e7.run_count} runs, {e7.wall_time_s:.0f} s "
           "of wall time.", "")
    md.add(CRITERIA, "")
    rows = []
    for criterion in ("strict", "tolerant"):
        e = e7.closest.get(criterion)
        label = _label(criterion)
        if e is None:
            rows.append([f"thesis conditions reproduced ({label})", "none found", "", ""])
            continue
        found = "exactly" if e.exact else "closest found"
        for i, same in enumerate([e, *e.also]):
            c = getattr(same, criterion)
            rows.append([f"thesis conditions reproduced ({label})" if i == 0 else "",
                         f"{found if i == 0 else 'as close'}: {_condition_text(same)}",
                         report.speed(c.asr), report.speed(c.pd)])
    md.table(["", "conditions", "ASR (m/s)", "PD (m/s)"], rows)
    md.figures(r.figures.get("E7", ()))
    md.add("Highest safe v_max, ASR / PD (m/s), strict and 5 cm (≥: the sweep ended on a run whose plant "
           f"failed {RETRIES + 1} times, so the answer is a lower bound):")
    md.table(["α", "u_max (m/s²)", "plant", "strict: ASR / PD", "5 cm: ASR / PD"],
             [[f"{e.alpha:g}", f"{e.u_max:g}", e.plant, _cell(e, "strict"), _cell(e, "tolerant")]
              for e in e7.pairs])
    _render_wind_bound(md, e7)
    e4 = e7.e4
    if e4 and e4.steady:
        s = e4.steady
        md.add(f"**E4 at α = {e4.alpha:g}.** The surveillance mission flown again with α = {e4.alpha:g}: "
               f"steady error after turns {report.fmt(s.median_m)} m at |v| = "
               f"{report.fmt(s.median_speed)} m/s (the interface's own lag there: "
               f"{report.fmt(s.predicted_lag_m)} m), against the thesis's about "
               f"{r.thesis_steady_error:g} m; run `{e4.name}`.", "")


def _render_wind_bound(md: report.Markdown, e7: E7) -> None:
    """The ASR's tracking error in wind against 2 v_max/k and against 2 v_max/k + 4 sqrt(alpha) d_max/k^2."""
    rows = []
    for sweep in e7.sweeps:
        measured = [run for run in sweep.runs if run.disturbed_bound_m]
        if not measured:
            continue
        worst = max(measured, key=lambda run: run.max_error_m / run.disturbed_bound_m)
        rows.append([f"{sweep.alpha:g}", f"{sweep.u_max:g}", sweep.plant, str(len(measured)),
                     str(sum(run.max_error_m > run.bound_m for run in measured)),
                     str(sum(run.max_error_m > run.disturbed_bound_m for run in measured)),
                     f"{worst.max_error_m / worst.disturbed_bound_m:.2f} at {worst.v_max:g} m/s "
                     f"(d_max {worst.d_max:.3f} m/s²)"])
    if not rows:
        return
    md.add("**The bound in wind.** The ASR's largest tracking error in each wind sweep against 2 v_max/k and "
           "against the bound with the disturbance term, 2 v_max/k + 4 √α d_max/k² (interface.py, MATH.md). "
           "d_max is (c/m)(|w̄| + 3|σ| + peak |r'|)², the drag at three turbulence standard deviations "
           "(`wind_d_max`), so a 3-sigma estimate, not a hard bound; on the quadrotor the attitude loop's lag "
           "(and any command lag or delay) is outside both bounds' assumptions.")
    md.table(["α", "u_max (m/s²)", "plant", "runs", "error > 2 v_max/k", "error > disturbed bound",
              "worst error / disturbed bound"], rows)


def draw(f: Figures, r: Any) -> None:
    """The map: per alpha, for each (plant, u_max) the ASR's strict margin over PD."""
    e7 = r.get(E7)
    if not e7 or not e7.pairs:
        return
    alphas, plants, u_maxes = e7.alphas, e7.plants, e7.u_maxes
    fig = file_figure(figsize=(4.2 * len(alphas) + 3.0, 0.45 * len(plants) + 2.0))
    axes = fig.subplots(1, len(alphas), squeeze=False, sharey=True)
    for ax, alpha in zip(axes[0], alphas, strict=True):
        margin = [[math.nan] * len(u_maxes) for _ in plants]
        for e in e7.pairs:
            if e.alpha != alpha:
                continue
            i, j = plants.index(e.plant), u_maxes.index(e.u_max)
            margin[i][j] = (e.strict.asr or 0.0) - (e.strict.pd or 0.0)
            ax.text(j, i, f"{_cell(e, 'strict').split(' (')[0]}\n5 cm: {report.speed(e.tolerant.asr)} / "
                    f"{report.speed(e.tolerant.pd)}", ha="center", va="center", fontsize=7)
        image = ax.imshow(margin, cmap="RdBu", vmin=-1.0, vmax=1.0, aspect="auto")
        ax.set_xticks(range(len(u_maxes)), [f"u_max {u:g}" for u in u_maxes])
        if ax is axes[0][0]:  # the rows are shared
            ax.set_yticks(range(len(plants)), plants, fontsize=7)
        else:
            ax.tick_params(labelleft=False)
        ax.set_title(f"α = {alpha:g}: ASR / PD strict (blue: ASR ahead)", fontsize=9)
    fig.colorbar(image, ax=axes[0].tolist(), label="ASR - PD, strict (m/s)")
    fig.savefig(f.path("E7", "e7_conditions.png", "E7: highest safe v_max, ASR / PD, per condition"), dpi=110,
                bbox_inches="tight")
