"""E3 (thesis figures 35 and 36): the narrow passage at 0.8 m/s, ASR and PD.

The mission through the corridor if its scenario can be flown, else the fixed route through it."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from planner_controller.control.laws import THESIS_LAWS
from planner_controller.scenario import REPO_ROOT
from planner_controller.studies.batch import Study, all_at_once
from planner_controller.studies.experiments.plan import NARROW_MISSION, NARROW_ROUTE, Collected, Plan, optional_scenario
from planner_controller.studies.experiments.records import Row, row
from planner_controller.studies.report import ASR, E3_KEYS, PD, Markdown, cells, fmt, gallery, relative

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E3"
PHASE = 1
DRAW_COST_S = 3.0  # s of CPU its figures take (measured), so that the costlier are drawn first
E3_SPEED = 0.8  # m/s, figures 35 and 36


@dataclass(frozen=True)
class E3:
    scenario: str  # relative to the repository
    mission: bool  # the mission was flown (else the fixed route)
    not_mission_because: str | None  # why not the mission
    v_max: float  # m/s
    rows: tuple[Row, ...]  # one per controller kind


def source(plan: Plan) -> tuple[Path, str | None]:
    """E3's narrow passage: the mission if it can be flown, else the fixed route; and why not the mission."""
    why = optional_scenario(plan, NARROW_MISSION)
    return (NARROW_ROUTE, why) if why else (NARROW_MISSION, None)


def studies(plan: Plan) -> dict[str, Study]:
    """The narrow passage at E3_SPEED, ASR and PD."""
    path, _ = source(plan)
    s = plan.scenario(path)
    if path == NARROW_ROUTE:
        jobs = [plan.route_job(path, E3_SPEED, s.controller.changed(kind), "e3", figures=True)
                for kind in THESIS_LAWS]
    else:
        jobs = [plan.mission_job(path, "e3", kind, E3_SPEED) for kind in THESIS_LAWS]
    return {"E3": Study("E3", all_at_once(jobs), sequential=False, possible=tuple(jobs))}


def collect(c: Collected) -> E3:
    path, why = source(c.plan)
    return E3(relative(path, REPO_ROOT), path == NARROW_MISSION, why, E3_SPEED,
              tuple(row(c.plan.folder, o, E3_KEYS) for o in c.outcomes["E3"]))


def by_kind(e3: E3) -> dict[Any, Any]:
    """The flown runs' values by controller kind."""
    return {x.values.get("controller"): x.values for x in e3.rows if x.run}


def summary(r: Any) -> list[list[str]]:
    e3 = r.of(E3)
    found = by_kind(e3)
    asr, pd = found.get(ASR, {}), found.get(PD, {})
    return [[f"E3: at {e3.v_max:g} m/s, ASR reaches the goal / PD collides", "yes / yes",
             f"{fmt(asr.get('completed'))} / {fmt(pd.get('collided'))}"]]


def render(md: Markdown, r: Any) -> None:
    e3 = r.of(E3)
    text = ("the mission (three global requests visited in order)" if e3.mission else
            "the fixed route through the corridor: " + (e3.not_mission_because or ""))
    md.add("## E3. Narrow passage (figures 35 and 36)", "",
           f"Scenario `{e3.scenario}`, {text}; both controllers at v_max {e3.v_max:g} m/s. Walls of "
           "obstacle cells stand beside every cell of the corridor, so cutting a corner is a collision.")
    md.table(["controller", "status", "completed", "collided", "left cells", "max excursion (m)",
              "min obstacle distance (m)", "max error (m)", "run"],
             [[*cells(x, E3_KEYS), md.run(x)] for x in e3.rows])
    gallery(md, r.figures.get("E3", ()), columns=2)


def findings(r: Any) -> list[str]:
    e3 = r.of(E3)
    rows = by_kind(e3)
    if ASR not in rows or PD not in rows:
        return []
    outcome = ("collides, as in the thesis" if rows[PD].get("collided")
               else "does not collide, unlike the thesis's")
    closest = {kind: fmt(rows[kind].get("min_obstacle_distance_m")) for kind in (ASR, PD)}
    return [f"- **E3**: in our corridor at {e3.v_max:g} m/s the PD baseline {outcome}; its "
            f"closest approach to a wall is {closest[PD]} m against the ASR's {closest[ASR]} m."]


def draw(f: Figures, r: Any) -> None:
    e3 = r.of(E3)
    for x in e3.rows:
        kind = x.values.get("controller") or x.name
        caption = f"E3: narrow passage, {str(kind).upper()} at {e3.v_max:g} m/s"
        f.trajectory_xy("E3", f"e3_xy_{kind}.png", caption + " (x-y)", x, REPO_ROOT / e3.scenario)
        f.trajectory_3d("E3", f"e3_3d_{kind}.png", caption, x, REPO_ROOT / e3.scenario)
