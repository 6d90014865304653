"""The random-world generator (tests/worlds.py): in its ranges, deterministic, and what the loader reads is
the world the oracle decides."""

from __future__ import annotations

import json
import tomllib

import numpy as np
import pytest

from planner_controller.scenario import ScenarioError, load
from tests.flights import clearance
from tests.worlds import DEAD_END, FAMILIES, LOCAL_RADIUS, world

SEEDS = range(60)


def test_worlds_are_seeded_and_in_range():
    worlds = [world(seed) for seed in SEEDS]
    assert worlds == [world(seed) for seed in SEEDS]
    assert {w.family for w in worlds} == set(FAMILIES)
    for w in worlds:
        nx, ny, nz = w.shape
        assert 8 <= nx <= 20 and 8 <= ny <= 20 and 3 <= nz <= 8, w.describe()
        assert 0.6 <= w.v_max <= 1.0
        assert w.start not in w.blocked and w.start not in w.grid.labels
    notes = " ".join(n for w in worlds for n in w.notes)
    for wall in ("curtain", "cup", "pocket", "on the mouth"):
        assert wall in notes, wall
    assert world(3) != world(4)


def test_local_requests_are_near_the_start_with_distinct_priorities():
    for w in (world(seed, "local") for seed in SEEDS):
        assert 2 <= len(w.local) <= 3
        assert sorted(r.priority for r in w.local) == list(range(len(w.local)))
        for r in w.local:
            assert max(abs(a - b) for a, b in zip(r.cell, w.start, strict=True)) <= LOCAL_RADIUS
            assert r.cell not in w.grid.labels and r.cell not in w.blocked


@pytest.mark.parametrize("family", [*(f for f in FAMILIES if f != "safety"), DEAD_END])  # safety: issue 10's own
@pytest.mark.parametrize("seed", [1, 2])
def test_the_loader_reads_the_world_the_oracle_decides(seed, family, double_integrator_fmu, tmp_path):
    w = world(seed, family)
    verdict = w.verdict()
    path = tmp_path / "w.toml"
    path.write_text(w.toml(double_integrator_fmu, 30.0))
    data = tomllib.loads(path.read_text())
    assert data["mission"]["formula"] == w.formula and data["vehicle"]["start"] == list(w.start)
    try:
        scenario = load(path)
    except ScenarioError as exc:
        # the loader refuses only what the oracle calls infeasible
        assert not verdict.feasible, f"{w.describe()}: refused although feasible: {exc}"
        return
    env = scenario.environment
    grid = w.grid
    cells = [(i, j, k) for i in range(w.shape[0]) for j in range(w.shape[1]) for k in range(w.shape[2])]
    assert [c for c in cells if env.is_free(c)] == [c for c in cells if grid.free(c)]
    assert {c: name for name, cs in env.global_requests.items() for c in cs} == dict(grid.labels)
    assert {r.cell for r in env.local_requests} == set(grid.local_cells)
    assert scenario.vehicle.start == w.start and scenario.run.duration == 30.0


def test_a_curtain_is_closed_but_for_its_gap():
    curtains = [w for w in (world(seed) for seed in SEEDS) if any(n.startswith("curtain") for n in w.notes)]
    assert len(curtains) >= 10
    for w in curtains:
        note = next(n for n in w.notes if n.startswith("curtain"))
        axis, c = "xy".index(note.split()[1]), int(note.split()[3])
        gap = {tuple(g) for g in json.loads(note.split(" gap ")[1])}
        plane = {cell for cell in _cells(w.shape) if cell[axis] == c}
        assert plane - w.blocked == gap, w.describe()


def _cells(shape):
    return [(i, j, k) for i in range(shape[0]) for j in range(shape[1]) for k in range(shape[2])]


def test_dead_ends_are_one_cell_wide_walled_all_round_and_end_in_a_request():
    """Each dead end (its cells in the world's notes) is open at its entrance only: every cell round it, the
    diagonal ones too, is an obstacle, off the grid, the corridor itself, or on the mouth's side of the
    entrance; a request sits at each end, and the family is outside the cycle of the six."""
    assert DEAD_END not in FAMILIES and all(world(seed).family != DEAD_END for seed in SEEDS)
    worlds = [world(seed, DEAD_END) for seed in SEEDS]
    corridors = 0
    turns = 0
    for w in worlds:
        ends = set()
        for note in (n for n in w.notes if n.startswith("dead end ")):
            cells = [tuple(c) for c in json.loads(note.removeprefix("dead end "))]
            corridors += 1
            ends.add(cells[-1])
            inward = tuple(b - a for a, b in zip(cells[0], cells[1], strict=True))
            turns += any(tuple(b - a for a, b in zip(p, q, strict=True)) != inward
                         for p, q in zip(cells, cells[1:], strict=False))
            for i, c in enumerate(cells):
                for d in np.ndindex(3, 3, 3):
                    n = tuple(x + y - 1 for x, y in zip(c, d, strict=True))
                    mouth_side = i == 0 and sum((x - y) * u for x, y, u in zip(n, c, inward, strict=True)) < 0
                    on_grid = all(0 <= x < m for x, m in zip(n, w.shape, strict=True))
                    assert n in cells or mouth_side or not on_grid or n in w.blocked, (w.describe(), c, n)
        assert ends == (set(w.grid.labels) | set(w.grid.local_cells) if ends else set()), w.describe()
        assert w.start not in w.blocked and 0.75 <= w.v_max <= 1.0
        for r in w.local:
            assert max(abs(a - b) for a, b in zip(r.cell, w.start, strict=True)) <= LOCAL_RADIUS
    assert corridors >= 2 * len(worlds) and turns >= corridors // 2
    assert {w.formula for w in worlds} == {"F a", "F(a & F b)", "F(a & F(b & F c))", "GF a & GF b"}
    assert sum(bool(w.local) for w in worlds) >= 10
    assert sum(w.verdict(tuple(r.cell for r in w.priority_order)).feasible for w in worlds[:20]) >= 18


def test_the_judge_measures_clearance_to_obstacles_and_the_grids_walls():
    """tests/flights.py's clearance, on world 1306's corner obstacle (18, 9, 2) and its wall x = 20."""
    w = world(1306)
    assert clearance(w, np.array([[19.5, 9.5, 2.5]])) == pytest.approx(0.5)  # between the box and the wall
    assert clearance(w, np.array([[19.02, 9.89, 2.5], [19.5, 9.5, 2.5]])) == pytest.approx(0.02)
    assert clearance(w, np.array([[19.3, 10.3, 2.5]])) == pytest.approx(np.hypot(0.3, 0.3))  # off its corner
    assert clearance(w, np.array([[18.5, 9.5, 2.5]])) == 0.0  # inside it
