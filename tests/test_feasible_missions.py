"""Missions written from the README alone, flown end to end on the quadrotor FMU through the command line.

The five missions of issue "Every feasible mission completes" (tests/missions/): one wall and F a & F b
with the default settings; a sequence behind a curtain of danger cells, and behind a curtain of
obstacles; reach-avoid over a ridge; F depot with local requests of two priorities; GF a & GF b & GF c
around a pocket. Then the missions that accept by holding (G !a, true), and infeasible missions, which
must be refused with one line and exit code 2.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from planner_controller import cli
from planner_controller.planning.ltl import lasso_satisfies
from planner_controller.planning.planner import verify_visits
from planner_controller.scenario import load

MISSIONS = Path(__file__).resolve().parent / "missions"


def run(scenario: Path, plant, out: Path) -> tuple[int, dict]:
    """`python -m planner_controller run` against the shared plant; returns the exit code and metrics.json."""
    code = cli.main(["run", str(scenario), "--plant", f"{plant[0]}:{plant[1]}", "--out", str(out)])
    (folder,) = out.iterdir()
    return code, json.loads((folder / "metrics.json").read_text())


@pytest.mark.parametrize(("name", "status"), [
    ("one_wall", "goal"),
    ("curtain", "held_safe"),  # once c is visited only G !danger is left: it holds
    ("curtain_obstacles", "held_safe"),
    ("ridge", "goal"),
    ("depot", "goal"),
    ("recurrence", "goal"),
])
def test_new_missions_complete_without_a_live_lock(name, status, quad_plant, tmp_path, capsys):
    scenario = load(MISSIONS / f"{name}.toml")
    code, m = run(MISSIONS / f"{name}.toml", quad_plant, tmp_path)
    assert code == 0 and m["status"] == status and m["completed"] is True, capsys.readouterr().out
    assert not m["collided"]
    assert m["livelocks_detected"] == 0 and m["fallback_switches"] == 0  # the issue saw up to 157 switches
    formula = scenario.mission.formula
    visits = [frozenset(v) for v in m["visits"]]
    if status == "held_safe":
        assert m["holding"] is True and lasso_satisfies(formula, visits, (frozenset(),))
    elif name == "recurrence":
        assert m["cycles"] >= 2 and m["mission_consistent"] is True
    else:
        assert verify_visits(formula, m["visits"])["mission_satisfied"] is True
    assert m["mission_satisfied"] in (True, None)
    if name == "depot":
        assert [s["name"] for s in m["local_requests_served"]] == ["fire", "help"]
        assert m["local_requests_in_priority_order"] is True


@pytest.mark.parametrize(("name", "status"), [("hold_away", "held_safe"), ("anything", "goal")])
def test_missions_that_accept_by_holding_fly_and_exit_0(name, status, quad_plant, tmp_path, capsys):
    code, m = run(MISSIONS / f"{name}.toml", quad_plant, tmp_path)
    assert code == 0 and m["status"] == status and m["completed"] is True
    held = "held        only a safety obligation was left: the vehicle held until the duration 5 s"
    assert (held in capsys.readouterr().out) is (status == "held_safe")
    assert m["plan_verified"] is True and m["mission_satisfied"] is True and not m["collided"]
    assert m["visits"] == [[]]  # nothing visited: the word is the empty letter for ever


WORLD = """
[environment]
shape = [8, 6, 1]
obstacle_boxes = [{{ lo = [{wall}, 0], hi = [{wall_hi}, 0] }}]
[requests]
global = {requests}
[mission]
formula = "{formula}"
[vehicle]
start = [1, 1, 0]
"""


@pytest.mark.parametrize(("wall", "requests", "formula", "field", "says"), [
    # a request behind a wall without a gap
    (("4, 0", "4, 5"), "{ a = [[6, 2, 0]] }", "F a", "requests.global.a[0]", "cut off"),
    # an empty language
    (("4, 0", "4, 5"), "{ a = [[2, 2, 0]] }", "F a & G !a", "mission.formula", "no accepting run"),
    # !h U g with g walled off by h: g's corner is closed by the wall x = 3 and the row of h at y = 3
    (("3, 3", "3, 5"), "{ g = [[1, 4, 0]], h = [[0, 3, 0], [1, 3, 0], [2, 3, 0]] }", "!h U g", "mission.formula",
     "no accepting run"),
])
def test_infeasible_missions_exit_2_with_one_line(wall, requests, formula, field, says, tmp_path, capsys):
    path = tmp_path / "infeasible.toml"
    path.write_text(WORLD.format(wall=wall[0], wall_hi=wall[1], requests=requests, formula=formula))
    code = cli.main(["run", str(path), "--out", str(tmp_path / "runs")])
    err = capsys.readouterr().err
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and field in err and says in err, err
    assert not (tmp_path / "runs").exists()  # refused before anything flies


def test_a_live_lock_on_what_the_map_cannot_foresee_is_one_episode_named_in_the_summary(quad_plant, tmp_path,
                                                                                       capsys):
    code, m = run(MISSIONS / "parked.toml", quad_plant, tmp_path)
    out = capsys.readouterr().out
    assert code == 0 and m["status"] == "goal" and not m["collided"]
    assert m["livelocks_detected"] == 1 and m["fallback_switches"] == 2  # in, and once out past the wall
    (cell,) = m["livelock_cells"]
    assert cell[0] < 10  # in front of the wall
    assert f"livelock    1 episode at {tuple(cell)}   fallback switches 2" in out
    assert "hint        something the map does not show" in out and "sensor_range" in out


def test_a_timeout_names_the_duration_and_where_it_came_from(quad_plant, tmp_path, capsys):
    short = tmp_path / "short.toml"
    short.write_text((MISSIONS / "one_wall.toml").read_text() + "[run]\nduration = 4.0\n")
    out_dir = tmp_path / "runs"
    out_dir.mkdir()
    code, m = run(short, quad_plant, out_dir)
    out = capsys.readouterr().out
    assert code == 1 and m["status"] == "timeout"
    assert "timeout     the duration 4 s ([run] duration of short.toml) ended before the mission completed" in out
    assert "hint        raise [run] duration" in out
    default = load(MISSIONS / "one_wall.toml")
    assert cli.duration_source(default) == "the default 60 s: one_wall.toml sets no [run] duration"

