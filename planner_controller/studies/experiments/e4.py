"""E4 (thesis figures 37-39): the surveillance mission: verification, trajectory, error, the steady error
after turns against the thesis's "about 0.15 m"."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from planner_controller.scenario import REPO_ROOT
from planner_controller.studies.batch import Study
from planner_controller.studies.experiments.plan import (
    SURVEILLANCE,
    Collected,
    Plan,
    mission_studies,
    optional_scenario,
)
from planner_controller.studies.experiments.records import Mission, mission, skipped_text
from planner_controller.studies.report import (
    LAG_NOTE,
    MISSION_HEADERS,
    MISSION_KEYS,
    MISSION_VERDICT,
    MOVING_FRACTION,
    STEADY_DEFINITION,
    Markdown,
    cells,
    fmt,
    link,
    paragraph,
    relative,
)

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E4"
PHASE = 1
DRAW_COST_S = 6.0  # s of CPU its figures take (measured), so that the costlier are drawn first
THESIS_STEADY_ERROR = 0.15  # m, section 6.3 ("the error tends to be stabilized at about 0.15")


@dataclass(frozen=True)
class E4(Mission):
    pass


def studies(plan: Plan) -> dict[str, Study]:
    return mission_studies(plan, NAME, SURVEILLANCE, "e4")


def collect(c: Collected) -> E4:
    return mission(E4, c.plan.folder, relative(SURVEILLANCE, REPO_ROOT), optional_scenario(c.plan, SURVEILLANCE),
                   c.outcomes.get("E4", []))


def summary(r: Any) -> list[list[str]]:
    e4 = r.of(E4)
    if not e4.flown:
        return []
    v = e4.row.values
    return [["E4: the trajectory satisfies the mission / bound violated", "yes / never",
             f"consistent: {fmt(v.get('mission_consistent'))}, {fmt(v.get('cycles'))} cycles, "
             f"satisfied: {fmt(v.get('mission_satisfied'), 'mission_satisfied')} / "
             f"{fmt(v.get('bound_violated'))}"],
            ["E4: steady error after turns", f"about {r.thesis_steady_error:g} m",
             f"{fmt(e4.steady.median_m)} m"]]


def render(md: Markdown, r: Any) -> None:
    e4 = r.of(E4)
    md.add("## E4. Surveillance mission (figures 37-39)", "",
           f"Scenario `{e4.scenario}`: formula 8 (photo and upload, in turn, forever) with the local "
           "requests assist and extinguish, served by priority within the sensor range.")
    if skipped_text(md, e4):
        return
    md.table([*MISSION_HEADERS, "run"], [[*cells(e4.row, MISSION_KEYS), md.run(e4.row)]])
    visits = " -> ".join("+".join(v) or "-" for v in e4.visits or ())
    md.add(f"Request visits, in order: {visits}. Local requests served, in order: "
           f"{fmt(e4.local_requests_served)}. Events: {link(md, e4.events, 'events.jsonl')}.", "")
    paragraph(md, MISSION_VERDICT)
    st = e4.steady
    paragraph(md, STEADY_DEFINITION.format(fraction=MOVING_FRACTION, settle=st.settle_s))
    md.table(["quantity", "thesis", "ours"], [
        ["steady error after turns (m)", f"about {r.thesis_steady_error:g}", fmt(st.median_m)],
        ["ticks / windows it is taken over", "", f"{st.ticks} / {st.windows}"],
        ["median speed of z over them (m/s)", "", fmt(st.median_speed)],
        ["the interface's steady lag at that speed, 2 α |v| / (k (1 + α)) (m)", "", fmt(st.predicted_lag_m)],
    ])
    paragraph(md, LAG_NOTE)
    md.figures(r.figures.get("E4", ()))


def findings(r: Any) -> list[str]:
    steady = r.of(E4).steady
    if steady is None or steady.median_m is None:
        return []
    return [f"- **E4**: our steady error after turns is {steady.median_m:.3f} m at |v| = "
            f"{steady.median_speed:.3f} m/s; the interface's own lag at that speed is "
            f"{fmt(steady.predicted_lag_m)} m. The thesis does not say at which v_max it flew "
            "the mission; its 0.15 m is the lag of its |v| = 0.48 m/s at α = 0.185."]


def draw(f: Figures, r: Any) -> None:
    e4 = r.of(E4)
    if not e4.flown:
        return
    scenario = REPO_ROOT / e4.scenario
    f.world("E4", "e4_world.png", "E4: surveillance mission in its environment", e4.row, scenario)
    f.trajectory_xy("E4", "e4_xy.png", "E4: the mission trajectory from above (figure 38)", e4.row,
                    scenario, obstacles=False)
    f.steady("E4", "e4_error.png", "E4: tracking error over time against the bound", e4.row, e4.steady)
