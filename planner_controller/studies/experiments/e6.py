"""E6 (beyond the thesis): the highest safe v_max against the interface's time scale k on the quadrotor, with
the defaults and with the gains of the tuning command; the bound 2 v_max / k as a theorem on the
double-integrator FMU.

Each quadrotor sweep climbs the E1 grid and stops at its first unsafe speed (`batch.until_unsafe`); the k = 1
sweep with the defaults is E1's ASR sweep, whose runs the engine flies once.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner_controller.control.interface import DEFAULT_ALPHA
from planner_controller.control.laws import law_class
from planner_controller.scenario import REPO_ROOT
from planner_controller.studies import report
from planner_controller.studies.batch import Outcome, Study, all_at_once, until_unsafe
from planner_controller.studies.experiments.plan import COMPARISON, ROUTES_DIR, Collected, Plan
from planner_controller.studies.experiments.records import ResultsError, RouteRow, Sweep, from_json, row, sweep, to_json
from planner_controller.studies.experiments.tuning import TUNE_OBJECTIVE, Tuned
from planner_controller.studies.report import (
    ASR,
    DI_INTRO,
    DI_KEYS,
    E6_ASR_KEYS,
    E6_INTRO,
    E6_KEYS,
    E6_PD_KEYS,
    PD,
    Markdown,
    bound_ratio,
    cells,
    failed_text,
    flown,
    fmt,
    join,
    next_cells,
    paragraph,
    speed,
    sweep_runs,
)

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E6"
PHASE = 1
NEEDS = ("E1",)  # the experiments whose records this one's is built from (PD with Table 1 is E1's)
DI_STUDY = "E6 double integrator"


@dataclass(frozen=True)
class E6Sweep(Sweep):
    """A sweep of the comparison route until its first unsafe speed."""

    study: str  # its study's name
    gains: str  # "defaults" or "tuned"
    kind: str  # controller kind
    k: float | None  # 1/s, the ASR's time scale (None for PD)


@dataclass(frozen=True)
class TunedGains:
    """What results.json says of a tuned controller."""

    gains_file: str | None  # relative to the experiments folder; a file given from outside keeps its path
    log: str | None  # the tuning command's output, relative to the experiments folder
    controller: Mapping[str, Any] | None  # the tuned controller section's values (but kind and gains_file)
    wall_time_s: float
    error: str | None  # one line, when there are no tuned gains


@dataclass(frozen=True)
class Tuning:
    objective: str  # the tuning command's --objective
    note: str | None  # why no gains were tuned, when none were
    kinds: Mapping[str, TunedGains]  # controller kind -> its tuned gains

    def to_json(self) -> dict[str, Any]:  # the kinds beside objective and note, as results.json has them
        return {"objective": self.objective, "note": self.note, **to_json(self.kinds)}

    @classmethod
    def from_json(cls, data: Any, path: str) -> Tuning:
        if not isinstance(data, dict) or not isinstance(data.get("objective"), str):
            raise ResultsError(f"{path}: expected a table with an objective, found {data!r}")
        kinds = {k: from_json(TunedGains, v, f"{path}.{k}") for k, v in data.items() if k not in ("objective", "note")}
        return cls(data["objective"], from_json(str | None, data.get("note"), f"{path}.note"), kinds)


@dataclass(frozen=True)
class DiRow:
    """The double integrator at one (k, v_max): the worst route's run against the bound."""

    k: float  # 1/s
    v_max: float  # m/s
    worst: RouteRow | None  # the run with the largest error / bound
    max_ratio: float | None  # 1, its max error / bound
    runs: tuple[RouteRow, ...]  # every route's run (listed)


@dataclass(frozen=True)
class DoubleIntegrator:
    speeds: tuple[float, ...]  # m/s
    k: tuple[float, ...]  # 1/s
    rows: tuple[DiRow, ...]


@dataclass(frozen=True)
class E6:
    route: str  # relative to the repository
    k: tuple[float, ...]  # 1/s, of the default-gains sweeps
    grid: tuple[float, ...]  # m/s
    u_max: float  # m/s^2, the comparison route's
    tuning: Tuning
    sweeps: tuple[E6Sweep, ...]
    pd_table_1: float | None  # m/s, PD with Table 1's highest safe v_max (E1)
    double_integrator: DoubleIntegrator


def k_sweeps(plan: Plan, base: Any, label: str, ks: Iterable[float]) -> dict[str, Study]:
    """One sweep per time scale k, each stopping at its first unsafe speed."""
    studies_ = {}
    for k in ks:
        jobs = plan.sweep(base.changed(ASR, k=k), "e6", tag=f"-{label}")
        name = f"E6 {label} k={k:g}"
        studies_[name] = Study(name, until_unsafe(jobs), sequential=True, possible=tuple(jobs))
    return studies_


def studies(plan: Plan) -> dict[str, Study]:
    """The default gains at every k of the config, and the double integrator."""
    out = k_sweeps(plan, plan.asr(COMPARISON), "defaults", plan.config.e6_k)
    jobs = [plan.route_job(ROUTES_DIR / route, v, plan.asr(ROUTES_DIR / route, k=k), "e6-di", tag="-di",
                           fmu="double_integrator")
            for k in plan.config.di_k for v in plan.config.di_speeds for route in plan.config.routes]
    out[DI_STUDY] = Study(DI_STUDY, all_at_once(jobs), sequential=False, possible=tuple(jobs))
    return out


def tuned_studies(plan: Plan, tuned: Mapping[str, Tuned]) -> dict[str, Study]:
    """With the tuned gains: the ASR's tuned alpha at every k (and at its tuned k), PD's tuned gains."""
    out: dict[str, Study] = {}
    asr = tuned.get(ASR)
    if asr is not None and asr.controller is not None:
        ks = sorted({*plan.config.e6_k, asr.controller.params["k"]})
        out.update(k_sweeps(plan, asr.controller, "tuned", ks))
    pd = tuned.get(PD)
    if pd is not None and pd.controller is not None:
        jobs = plan.sweep(pd.controller.changed(PD), "e6", tag="-tuned")
        out["E6 pd tuned"] = Study("E6 pd tuned", until_unsafe(jobs), sequential=True,
                                   possible=tuple(jobs))
    return out


def tuned_reserve(plan: Plan) -> int:
    """The runs to reserve on the bar for the tuned sweeps before the tuning ends: the ASR's at every k and
    at its tuned k, and PD's, each over the grid."""
    return (len(plan.config.e6_k) + 2) * len(plan.config.grid)


def _tuned(t: Tuned, folder: Path) -> TunedGains:
    """A tuned controller; a gains file given from outside keeps its full path."""
    spec = dict(t.controller.params) if t.controller is not None else None
    inside = t.gains is not None and t.gains.resolve().is_relative_to(folder.resolve())
    return TunedGains((report.relative(t.gains, folder) if inside else str(t.gains)) if t.gains else None,
                      report.relative(t.log, folder) if t.log else None, spec, t.wall_time_s, t.error)


def _di_rows(folder: Path, outcomes: list[Outcome]) -> tuple[DiRow, ...]:
    groups: dict[tuple[float, float], list[Outcome]] = {}
    for o in outcomes:
        groups.setdefault((o.job.controller.params["k"], o.job.v_max), []).append(o)
    rows = []
    for (k, v), group in sorted(groups.items()):
        shown = [row(folder, o, DI_KEYS, cls=RouteRow, route=o.job.scenario.stem) for o in group]
        worst = max((x for x in shown if x.run and bound_ratio(x) is not None), default=None, key=bound_ratio)
        rows.append(DiRow(k, v, worst, bound_ratio(worst) if worst else None,
                          tuple(row(folder, o, DI_KEYS, True, RouteRow, route=o.job.scenario.stem)
                                for o in group)))
    return tuple(rows)


def collect(c: Collected) -> E6:
    folder, config = c.plan.folder, c.plan.config
    sweeps = []
    for name, group in c.outcomes.items():
        if not name.startswith("E6 ") or name == DI_STUDY or not group:
            continue
        controller = group[0].job.controller
        time_scale = "k" in law_class(controller.kind).parameters()  # the ASR's k, which the E6 sweeps vary
        sweeps.append(E6Sweep(**sweep(folder, group, E6_KEYS[controller.kind], shown=False),
                              study=name, gains="tuned" if "tuned" in name else "defaults", kind=controller.kind,
                              k=controller.params["k"] if time_scale else None))
    tuning = Tuning(TUNE_OBJECTIVE, c.tuning_note, {kind: _tuned(t, folder) for kind, t in c.tuned.items()})
    di = DoubleIntegrator(config.di_speeds, config.di_k, _di_rows(folder, c.outcomes[DI_STUDY]))
    return E6(report.relative(COMPARISON, REPO_ROOT), config.e6_k, config.grid,
              c.plan.scenario(COMPARISON).controller.params["u_max"], tuning, tuple(sweeps),
              c.done["E1"].sweeps[PD].max_safe_v_max, di)


def summary(r: Any) -> list[list[str]]:
    return []


def _tuning(md: Markdown, tuning: Tuning) -> None:
    for kind, t in tuning.kinds.items():
        if t.error:
            md.add(f"- Tuning {kind.upper()} failed: {t.error}")
            continue
        keys = law_class(kind).parameters()  # its parameters, in the law's order
        gains = ", ".join(f"{k} = {t.controller[k]:.4g}" for k in keys if k in t.controller)
        where = f" (`{t.gains_file}`)" if t.gains_file else ""
        md.add(f"- Tuned {kind.upper()} ({t.wall_time_s:.0f} s): {gains}{where}")
    if tuning.note:
        md.add(f"- Tuned gains: {tuning.note}.")
    md.add("")


def render(md: Markdown, r: Any) -> None:
    e6 = r.of(E6)
    tuning = e6.tuning
    md.add("## E6. Beyond the thesis", "",
           "### The highest safe v_max against the time scale k (quadrotor)", "")
    paragraph(md, E6_INTRO.format(ks=join(e6.k), objective=tuning.objective, alpha=f"{DEFAULT_ALPHA:g}"))
    _tuning(md, tuning)
    asr = sorted((s for s in e6.sweeps if s.kind == ASR), key=lambda s: (s.gains, s.k))
    tuned = tuning.kinds.get(ASR)
    tuned_k = (tuned.controller or {}).get("k") if tuned else None
    md.table(["ASR gains", "α", "k (1/s)", "highest safe v_max (m/s)", "max excursion (m)", "max error (m)",
              "bound (m)", "violated", "next step (m/s)", "its status", "its max excursion (m)", "runs"],
             [[s.gains + (", the tuned k" if s.gains == "tuned" and s.k == tuned_k else ""),
               *(cells(s.boundary, E6_ASR_KEYS) if s.boundary else ["", f"{s.k:.4g}", "none", *[""] * 4]),
               *next_cells(s), sweep_runs(md, s)] for s in asr])
    pd = [s for s in e6.sweeps if s.kind == PD]
    if pd:
        md.table(["PD gains", "kp xy", "kd xy", "kp z", "kd z", "highest safe v_max (m/s)",
                  "max excursion (m)", "max error (m)", "next step (m/s)", "its status",
                  "its max excursion (m)", "runs"],
                 [[s.gains, *(cells(s.boundary, E6_PD_KEYS) if s.boundary else [*[""] * 4, "none", "", ""]),
                   *next_cells(s), sweep_runs(md, s)] for s in pd])
    md.add(f"PD with Table 1 (E1): {speed(e6.pd_table_1)} m/s.", "")
    md.figures(r.figures.get("E6", ()))
    di = e6.double_integrator
    md.add("### The bound as a theorem (double integrator)", "")
    paragraph(md, DI_INTRO.format(routes=len(r.config.routes), speeds=join(di.speeds), ks=join(di.k)))
    md.table(["k (1/s)", "v_max (m/s)", "max error (m)", "bound (m)", "input bound within u_max",
              "max error / bound", "worst route", "run"],
             [[*cells(x.worst, DI_KEYS), fmt(x.max_ratio), x.worst.route if x.worst else "n/a", md.run(x.worst)]
              for x in di.rows])
    ratios = [x.max_ratio for x in di.rows if x.max_ratio is not None]
    if ratios:
        verdict = "below 1: the theorem holds in every run" if max(ratios) < 1 else "NOT below 1"
        runs, failed = flown((x for found in di.rows for x in found.runs), link="folder")
        md.add(f"Largest ratio over all {len(runs)} runs: {max(ratios):.3f} ({verdict}{failed_text(failed)}).", "")
    md.figures(r.figures.get("E6 di", ()))


def findings(r: Any) -> list[str]:
    e6 = r.of(E6)
    defaults = sorted((x for x in e6.sweeps if x.kind == ASR and x.gains == "defaults"), key=lambda x: x.k)
    if len(defaults) <= 1:
        return []
    at_k = [f"{'at least ' if x.end_of_grid else ''}{speed(x.max_safe_v_max)} m/s at k = {x.k:g}"
            for x in defaults]
    return [f"- **E6**: the time scale is the knob the thesis left at 1: with α = {DEFAULT_ALPHA:g} the ASR's "
            f"highest safe v_max is {', '.join(at_k)} (PD with Table 1: {speed(e6.pd_table_1)} m/s)."]


def draw(f: Figures, r: Any) -> None:
    e6 = r.of(E6)
    f.safe_vs_k("E6", "e6_safe_vs_k.png", "E6: highest safe v_max on the comparison route against k", e6,
                e6.u_max)
    if e6.double_integrator.rows:
        f.bound_ratios("E6 di", "e6_double_integrator.png",
                       "E6: the bound on the double integrator (max over the routes)", e6.double_integrator)
