"""E2 (thesis figures 40-42): the tracking error against the bound 2 v_max / k on the Appendix-A routes."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from planner_controller.studies.batch import Study, all_at_once
from planner_controller.studies.experiments.plan import ROUTES_DIR, Collected, Plan
from planner_controller.studies.experiments.records import RouteRow, Steady, row, steady
from planner_controller.studies.report import E2_KEYS, Markdown, RunFolder, cells, failed_text, flown, fmt, join

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E2"
PHASE = 1


@dataclass(frozen=True)
class Interface:
    alpha: float  # 1
    k: float  # 1/s


@dataclass(frozen=True, kw_only=True)
class E2Row(RouteRow):
    interface: Interface | None = None  # the run's own ASR gains (None when it failed)
    steady: Steady | None = None


@dataclass(frozen=True)
class E2:
    speeds: tuple[float, ...]  # m/s
    routes: tuple[str, ...]  # route file names
    rows: tuple[E2Row, ...]


def studies(plan: Plan) -> dict[str, Study]:
    """The ASR on every Appendix-A route at every E2 speed."""
    jobs = [plan.route_job(ROUTES_DIR / route, v, plan.asr(ROUTES_DIR / route), "e2")
            for v in plan.config.e2_speeds for route in plan.config.routes]
    return {"E2": Study("E2", all_at_once(jobs), sequential=False, possible=tuple(jobs))}


def collect(c: Collected) -> E2:
    rows = []
    for o in c.outcomes["E2"]:
        extra = {}
        if o.folder is not None:
            run = RunFolder(o.folder, c.plan.folder)
            extra = {"interface": Interface(run.metric("interface.alpha"), run.metric("interface.k")),
                     "steady": steady(run)}
        rows.append(row(c.plan.folder, o, E2_KEYS, cls=E2Row, route=o.job.scenario.stem, **extra))
    return E2(c.plan.config.e2_speeds, c.plan.config.routes, tuple(rows))


def interface_text(rows: Iterable[E2Row]) -> str:
    """The ASR gains of the rows: " (α = 1, k = 1)", or each pair if they differ."""
    pairs = sorted({(x.interface.alpha, x.interface.k) for x in rows if x.interface})
    return f" ({'; '.join(f'α = {a:g}, k = {k:g}' for a, k in pairs)})" if pairs else ""


def summary(r: Any) -> list[list[str]]:
    e2 = r.of(E2)
    counted, failed = flown(e2.rows)
    violated = sum(bool(x.values.get("bound_violated")) for x in counted)
    return [[f"E2: bound violated on the {len(e2.routes)} routes at {join(e2.speeds)} m/s", "never",
             f"{violated} of {len(counted)} runs{failed_text(failed)}"]]


def render(md: Markdown, r: Any) -> None:
    e2 = r.of(E2)
    md.add("## E2. Tracking error against the bound on the Appendix-A routes (figures 40-42)", "",
           f"ASR{interface_text(e2.rows)} on {len(e2.routes)} routes at {join(e2.speeds)} m/s. "
           "The steady error is the median error over the ticks at which z moves, 2 s or more after a turn "
           "(defined under E4).")
    counted, failed = flown(e2.rows)
    lines = []
    for v in e2.speeds:
        rows = [x for x in counted if x.values.get("v_max") == v]
        worst = max(rows, key=lambda x: x.values["max_tracking_error_m"], default=None)
        violated = sum(bool(x.values.get("bound_violated")) for x in rows)
        bounds = sorted({x.values["bound_m"] for x in rows if x.values.get("bound_m") is not None})
        lines.append([f"{v:g}", fmt(worst.values["max_tracking_error_m"]) if worst else "n/a",
                      worst.route if worst else "n/a", ", ".join(fmt(b) for b in bounds) or "n/a",
                      f"{violated} of {len(rows)}"])
    md.table(["v_max (m/s)", "largest max error (m)", "on route", "bound 2 v_max / k (m)",
              "runs violating it"], lines)
    if failed:
        md.add(f"{failed} of the {len(e2.rows)} runs failed and are not counted above (see the runs that "
               "failed).", "")
    md.table(["route", "v_max (m/s)", "max error (m)", "bound (m)", "violated", "steady error (m)", "run"],
             [[x.route, *cells(x, E2_KEYS), fmt(x.steady.median_m if x.steady else None), md.run(x)]
              for x in e2.rows])
    md.figures(r.figures.get("E2", ()))


def findings(r: Any) -> list[str]:
    return []


def draw(f: Figures, r: Any) -> None:
    e2 = r.of(E2)
    for v in e2.speeds:
        f.errors("E2", f"e2_error_v{v:g}.png", f"E2: tracking error of the Appendix-A routes at v_max {v:g} m/s",
                 [x for x in e2.rows if x.values.get("v_max") == v])
