"""E1 (thesis section 6.2, figures 16-34): the highest safe v_max on the comparison route, ASR and PD.

The full grid for both controllers; the runs at the thesis's speeds draw their own figures. "Safe": the run
reached its goal and the vehicle never left the assigned cells; the answer of a sweep is `report.max_safe_speed`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from planner_controller.control.laws import THESIS_LAWS
from planner_controller.scenario import REPO_ROOT
from planner_controller.studies import report
from planner_controller.studies.batch import Study, all_at_once
from planner_controller.studies.experiments.plan import COMPARISON, Collected, Plan
from planner_controller.studies.experiments.records import Row, Sweep, highest, sweep, tolerably_safe
from planner_controller.studies.report import (
    ASR,
    E1_BOUNDARY_KEYS,
    E1_RUN_KEYS,
    PD,
    TOLERANCE_M,
    Markdown,
    cells,
    row_at,
    speed,
)

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E1"
PHASE = 1
DRAW_COST_S = 3.0  # s of CPU its figures take (measured), so that the costlier are drawn first
KINDS = THESIS_LAWS  # the laws E1 compares
THESIS_MAX_SAFE = {ASR: 1.4, PD: 0.9}  # m/s, thesis section 6.2
THESIS_E1_SPEEDS = {ASR: (0.4, 0.8, 1.2, 1.4), PD: (0.4, 0.6, 0.8, 0.9)}  # m/s, figures 16-19 and 25-28
THESIS_E1_ERROR_SPEEDS = (0.3, 1.4)  # m/s, figures 33 and 34 (ASR)
# m/s, the E1 runs that draw their own figures
E1_FIGURES = {ASR: (*THESIS_E1_SPEEDS[ASR], *THESIS_E1_ERROR_SPEEDS), PD: THESIS_E1_SPEEDS[PD]}


@dataclass(frozen=True)
class E1Sweep(Sweep):
    """One controller's sweep, beside the thesis's answer."""

    thesis_max_safe_v_max: float  # m/s
    tolerant_max_safe_v_max: float | None  # m/s, never more than TOLERANCE_M outside the cells


@dataclass(frozen=True)
class RouteShape:
    cells: int
    turns_in_plane: int
    climbs: int
    descents: int


@dataclass(frozen=True)
class E1:
    route: str  # the scenario file, relative to the repository
    route_shape: RouteShape | None
    grid: tuple[float, ...]  # m/s
    sweeps: dict[str, E1Sweep]  # controller kind -> its sweep


def studies(plan: Plan) -> dict[str, Study]:
    """The full grid on the comparison route, for ASR and for PD (figures at the thesis's speeds)."""
    out = {}
    for kind in KINDS:
        controller = plan.scenario(COMPARISON).controller.changed(kind)
        jobs = plan.sweep(controller, "e1", figures=E1_FIGURES[kind])
        out[f"E1 {kind}"] = Study(f"E1 {kind}", all_at_once(jobs), sequential=False,
                                  possible=tuple(jobs))
    return out


def collect(c: Collected) -> E1:
    folder = c.plan.folder
    sweeps = {}
    for kind in KINDS:
        outcomes = c.outcomes[f"E1 {kind}"]
        tolerant = highest(outcomes, [tolerably_safe(o) for o in outcomes])
        sweeps[kind] = E1Sweep(**sweep(folder, outcomes, E1_BOUNDARY_KEYS, shown=True),
                               thesis_max_safe_v_max=THESIS_MAX_SAFE[kind], tolerant_max_safe_v_max=tolerant)
    shape = RouteShape(**report.route_shape(c.plan.scenario(COMPARISON).route))
    return E1(report.relative(COMPARISON, REPO_ROOT), shape, c.plan.config.grid, sweeps)


def summary(r: Any) -> list[list[str]]:
    return [[f"E1: highest safe v_max, {kind.upper()}", f"{s.thesis_max_safe_v_max:g} m/s",
             f"{speed(s.max_safe_v_max)} m/s"] for kind, s in r.of(E1).sweeps.items()]


def _route_text(shape: RouteShape | None) -> str:
    if not shape:
        return ""
    parts = [f"{shape.turns_in_plane} turns in the plane", f"{shape.climbs} climbs"]
    parts += [f"{shape.descents} descents"] if shape.descents else []
    return f" ({shape.cells} cells: {', '.join(parts)})"


def _sweep_cells(md: Markdown, row: Row | None) -> list[str]:
    """One controller's cells of a row of E1's every-run table (the speed is the row's first cell)."""
    return [*cells(row, E1_RUN_KEYS[1:]), md.run(row)]


def render(md: Markdown, r: Any) -> None:
    e1, figures = r.of(E1), r.figures
    grid, sweeps = e1.grid, e1.sweeps
    md.add("## E1. Velocity sweep on the comparison route (figures 16-34)", "",
           f"Route `{e1.route}`{_route_text(e1.route_shape)}, v_max on the "
           f"grid {grid[0]:g} ... {grid[-1]:g} m/s ({len(grid)} speeds), ASR and PD, the same u_max.")
    md.table(["controller", "thesis (m/s)", "ours: v_max (m/s)", "max excursion (m)", "max error (m)",
              "next step (m/s)", "its status", "its max excursion (m)", "5 cm: v_max (m/s)", "runs"],
             [[kind.upper(), f"{s.thesis_max_safe_v_max:g}", *cells(s.boundary, E1_BOUNDARY_KEYS),
               *report.next_cells(s), speed(s.tolerant_max_safe_v_max), report.sweep_runs(md, s)]
              for kind, s in sweeps.items()])
    md.add("Strict (ours: v_max): never outside the assigned cells on any 5 ms tick; 5 cm: never more than "
           f"{TOLERANCE_M:g} m outside them (the thesis judged by eye from its plots).")
    md.figures(figures.get("E1", ()))
    md.add("Every run of the sweep (excursion: the largest distance of r outside the assigned cells):")
    headers = ("status", "left cells", "excursion (m)", "max error (m)", "run")
    md.table(["v_max (m/s)", *[f"{kind.upper()} {h}" for kind in sweeps for h in headers]],
             [[f"{v:g}", *[c for kind in sweeps for c in _sweep_cells(md, row_at(sweeps[kind].runs, v))]]
              for v in grid])
    for kind in sweeps:
        if figures.get(f"E1 {kind}"):
            md.add(f"{kind.upper()} trajectories in the x-y plane (green z, red r, yellow the error at the "
                   "same instant) at the thesis's speeds that are on our grid, and at our boundary and its "
                   "next step (each run folder has the 3D view too):")
            report.gallery(md, figures[f"E1 {kind}"])
    if figures.get("E1 error"):
        md.add("Tracking error of the ASR against its bound 2 v_max / k (figures 33 and 34):")
        report.gallery(md, figures["E1 error"], columns=2)


def findings(r: Any) -> list[str]:
    sweeps = r.of(E1).sweeps
    asr, pd = sweeps[ASR].max_safe_v_max, sweeps[PD].max_safe_v_max
    if asr is None or pd is None:
        return []
    relation = "as fast as" if asr == pd else "faster than"
    order = ("the thesis's order (ASR faster than PD)" if asr > pd else
             f"the opposite of the thesis's order: our PD baseline is {relation} our ASR at k = 1")
    return [f"- **E1**: ASR {asr:g} m/s against the thesis's 1.4, PD {pd:g} m/s against 0.9: {order}."]


def draw(f: Figures, r: Any) -> None:
    e1 = r.of(E1)
    f.sweep("E1", "e1_sweep.png", "E1: comparison route, safety and tracking error against v_max", e1.sweeps)
    for kind, s in e1.sweeps.items():
        thesis = [v for v in r.thesis_e1_speeds[kind] if v in e1.grid]
        ours = [x.values["v_max"] for x in (s.boundary, s.next) if x]
        for v in sorted({*thesis, *ours}):
            f.trajectory_xy(f"E1 {kind}", f"e1_xy_{kind}_v{v:g}.png", f"{kind.upper()} at v_max {v:g} m/s",
                            row_at(s.runs, v), REPO_ROOT / e1.route)
    for v in r.thesis_e1_error_speeds:
        found = row_at(e1.sweeps[ASR].runs, v)
        if found is not None:
            f.errors("E1 error", f"e1_error_asr_v{v:g}.png", f"E1: ASR tracking error at v_max {v:g} m/s",
                     [found], label_key="name")
