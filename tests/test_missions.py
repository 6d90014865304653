"""Missions flown end to end on the quadrotor FMU: the planner, the 200 Hz loop, the plant process, verification."""

from __future__ import annotations

import json
from pathlib import Path

from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.planning.planner import verify_visits
from planner_controller.scenario import load

REPO = Path(__file__).resolve().parent.parent


def events_of(folder: Path) -> list[dict]:
    return [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]


def test_surveillance_passes_its_verification(quad_plant, tmp_path):
    scenario = load(REPO / "scenarios" / "surveillance.toml")
    result = runtime.run_route(scenario, tmp_path, plant=quad_plant, figures=False)
    m = result.metrics
    assert result.status is ExitStatus.GOAL, result.fault
    assert m["mission_consistent"] is True and m["plan_verified"] is True
    assert m["cycles"] >= 2
    assert [v for v in m["visits"] if v] [:4] == [["photo"], ["upload"], ["photo"], ["upload"]]
    served = [s["name"] for s in m["local_requests_served"]]
    assert sorted(served) == ["assist", "extinguish"]
    assert m["local_requests_in_priority_order"] is True
    assert not m["collided"]
    # the run's own record says the same: the visit events, checked again with Spot
    visits = [e["labels"] for e in events_of(result.folder) if e["event"] == "visit"]
    assert verify_visits(scenario.mission.formula, visits)["mission_consistent"] is True


def test_narrow_passage_visits_the_requests_in_order(quad_plant, tmp_path):
    scenario = load(REPO / "scenarios" / "narrow_passage.toml")
    result = runtime.run_route(scenario, tmp_path, plant=quad_plant, figures=False)
    m = result.metrics
    assert result.status is ExitStatus.GOAL, result.fault
    assert m["mission_satisfied"] is True
    labels = [v[0] for v in m["visits"] if v]
    assert labels == sorted(labels)  # a, b, c
    assert len(labels) == 3
