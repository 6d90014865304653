"""E5 (thesis figure 43): the fine-resolution area: trajectory and the planner's mode switches."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from planner_controller.scenario import REPO_ROOT
from planner_controller.studies.batch import Study
from planner_controller.studies.experiments.plan import FINE_AREA, Collected, Plan, mission_studies, optional_scenario
from planner_controller.studies.experiments.records import Mission, mission, skipped_text
from planner_controller.studies.report import MISSION_HEADERS, MISSION_KEYS, Markdown, cells, fmt, link, relative

if TYPE_CHECKING:
    from planner_controller.studies.report_figures import Figures

NAME = "E5"
PHASE = 1
DRAW_COST_S = 2.5  # s of CPU its figures take (measured), so that the costlier are drawn first


@dataclass(frozen=True)
class E5(Mission):
    pass


def studies(plan: Plan) -> dict[str, Study]:
    return mission_studies(plan, NAME, FINE_AREA, "e5")


def collect(c: Collected) -> E5:
    return mission(E5, c.plan.folder, relative(FINE_AREA, REPO_ROOT), optional_scenario(c.plan, FINE_AREA),
                   c.outcomes.get("E5", []))


def modes(e5: E5) -> list[str]:
    return ["receding_horizon", *(s["mode"] for s in e5.mode_switches)]


def summary(r: Any) -> list[list[str]]:
    e5 = r.of(E5)
    if not e5.flown:
        return []
    return [["E5: flies through the fine area, then back to the coarse grid", "yes",
             f"{fmt(e5.row.values.get('completed'))}; modes: {' -> '.join(modes(e5))}"]]


def render(md: Markdown, r: Any) -> None:
    e5 = r.of(E5)
    md.add("## E5. Fine-resolution area (figure 43)", "",
           f"Scenario `{e5.scenario}`: a coarse cell blocked at the grid's resolution but passable at a "
           "finer one; the planner switches to the fine resolution (at v_slow), then back to the receding "
           "horizon.")
    if skipped_text(md, e5):
        return
    md.table([*MISSION_HEADERS, "run"], [[*cells(e5.row, MISSION_KEYS), md.run(e5.row)]])
    switches = e5.mode_switches
    md.add(f"Mode switches ({len(switches)}, from {link(md, e5.events, 'events.jsonl')}):")
    md.table(["t (s)", "from", "to", "reason", "cell"],
             [[f"{s['t']:.3f}", s["previous"], s["mode"], s.get("reason", ""), str(s.get("cell"))]
              for s in switches])
    md.figures(r.figures.get("E5", ()))


def findings(r: Any) -> list[str]:
    return []


def draw(f: Figures, r: Any) -> None:
    e5 = r.of(E5)
    if not e5.flown:
        return
    f.world("E5", "e5_world.png", "E5: the fine-resolution area", e5.row, REPO_ROOT / e5.scenario)
    f.modes("E5", "e5_modes.png", "E5: planner modes over time", e5.row, e5.mode_switches)
