"""Issue 10's property on seeded random worlds: every infeasible mission is refused with exit 2 and one line,
every feasible one completes, reads an accepted word, never collides, and flies at most 3x the optimal path.

The worlds, the oracle and the judge are tests/worlds.py, tests/oracle.py and tests/flights.py, written from
the team's semantics without the planner's code. This is the fast subset (54 seeds, 9 per mission family, on
8-9 cells a side and 3 high, in-process link, and 6 of the dead-end family); `make bench` flies 500 bigger ones
and 100 bigger dead-end ones (bench/random_worlds.py). Seed 1306 of the bench, full size, is here too.
A failure names the seed, the family, the formula, the world and everything that went wrong; fly it again
with `python -m bench.random_worlds --first-seed SEED --worlds 1 --out DIR` for the bigger worlds, or this
test with `-k "seed_N-"`.
"""

from __future__ import annotations

import shutil

import pytest

from tests.flights import fly
from tests.worlds import DEAD_END, FAMILIES, world

FAST_SEEDS = range(9 * len(FAMILIES))
FAST_SIDE, FAST_HEIGHT = 9, 3  # cells: the smallest worlds the generator makes
FAST_DEAD_END_SEEDS = range(6)  # the dead-end family (tests/worlds.py), on the smallest worlds too


@pytest.mark.parametrize("seed", FAST_SEEDS, ids=lambda s: f"seed_{s}-{FAMILIES[s % len(FAMILIES)]}")
def test_random_world(seed, double_integrator_fmu, tmp_path):
    _passes(world(seed, max_side=FAST_SIDE, max_height=FAST_HEIGHT), double_integrator_fmu, tmp_path)


@pytest.mark.parametrize("seed", FAST_DEAD_END_SEEDS, ids=lambda s: f"seed_{s}")
def test_dead_end_world(seed, double_integrator_fmu, tmp_path):
    _passes(world(seed, DEAD_END, max_side=FAST_SIDE, max_height=FAST_HEIGHT), double_integrator_fmu, tmp_path)


def test_bench_seed_1306_reverses_at_a_dead_end_without_touching_the_corner(double_integrator_fmu, tmp_path):
    """The bench's world 1306 (20 x 20 x 6, `F a` with local requests at 0.97 m/s): the vehicle serves l2 at
    the end of a one-cell-wide corridor at (19, 9, 2), reverses and turns; r once crossed the obstacle at
    (18, 9, 2) at t = 4.13 s (controller.py, "Waiting for the vehicle")."""
    w = world(1306)
    assert (w.family, w.formula, w.v_max, w.shape) == ("local", "F a", 0.97, (20, 20, 6))
    assert (18, 9, 2) in w.blocked and any(r.cell == (19, 9, 2) for r in w.local)
    _passes(w, double_integrator_fmu, tmp_path)


def _passes(w, fmu, tmp_path):
    outcome = fly(w, fmu, tmp_path)
    if outcome.problems:
        pytest.fail(outcome.report(), pytrace=False)
    shutil.rmtree(tmp_path / "runs", ignore_errors=True)  # megabytes of messages; a failing run keeps its folder


def test_the_fast_subset_has_both_verdicts_in_every_family_it_can():
    """The subset is worth running: feasible worlds in every family, and infeasible ones among them."""
    worlds = [world(seed, max_side=FAST_SIDE, max_height=FAST_HEIGHT) for seed in FAST_SEEDS]
    verdicts = [(w.family, w.verdict().feasible) for w in worlds]
    assert {family for family, feasible in verdicts if feasible} == set(FAMILIES)
    assert sum(not feasible for _, feasible in verdicts) >= 5
