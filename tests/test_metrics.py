"""Run metrics: distances to obstacles, fine-resolution obstacles, and agreement with the runtime's collision check."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner_controller.flight import metrics
from planner_controller.flight.runtime import collides
from planner_controller.scenario import load

REPO = Path(__file__).resolve().parent.parent


def test_distance_to_boxes_is_zero_inside_and_euclidean_outside():
    lo, hi = np.array([[0.0, 0.0, 0.0]]), np.array([[1.0, 1.0, 1.0]])
    points = np.array([[0.5, 0.5, 0.5], [2.0, 0.5, 0.5], [2.0, 2.0, 0.5], [-3.0, 0.5, 5.0]])
    assert metrics.distance_to_boxes(points, lo, hi) == pytest.approx([0.0, 1.0, np.sqrt(2.0), 5.0])
    assert np.isinf(metrics.distance_to_boxes(points, np.empty((0, 3)), np.empty((0, 3)))).all()


@pytest.mark.parametrize("name", ["fine_area", "narrow_passage_route", "surveillance"])
def test_metrics_obstacles_are_exactly_the_collisions_of_the_runtime(name):
    """A run that stops with status collision must also say collided in its metrics, and the other way round."""
    env = load(REPO / "scenarios" / f"{name}.toml").environment
    lo, hi = metrics.obstacle_boxes(env)
    rng = np.random.default_rng(3)
    points = rng.uniform(0.0, np.array(env.shape) * env.cell_size, size=(4000, 3))
    if env.fine_regions:  # sample the fine regions densely too
        cells = np.array([r.cell for r in env.fine_regions], dtype=float)
        picks = cells[rng.integers(len(cells), size=4000)]
        points = np.vstack([points, (picks + rng.uniform(0.0, 1.0, size=(4000, 3))) * env.cell_size])
    inside = metrics.distance_to_boxes(points, lo, hi) == 0.0
    expected = np.array([collides(env, p) for p in points])
    assert inside.any()
    assert (inside == expected).all()


def test_a_trace_through_a_fine_obstacle_collides():
    env = load(REPO / "scenarios" / "fine_area.toml").environment
    region = env.fine_regions[0]
    fine = env.cell_size / region.refinement
    local = sorted(region.obstacles)[0]
    point = np.array(region.cell) * env.cell_size + (np.array(local) + 0.5) * fine
    r = np.array([point - [0.5, 0.0, 0.0], point])
    m = metrics.route_metrics(np.array([0.0, 0.005]), r, r, 1.0, env, {tuple(region.cell)})
    assert m["collided"] is True and m["min_obstacle_distance_m"] == 0.0


def test_a_run_that_ends_in_a_collision_says_collided(tmp_path):
    """The state that ends a run by collision comes after the last trace row: metrics.json must still say so."""
    from planner_controller import api

    overshoot = {"name": "overshoot", "environment": {"shape": [3, 2, 1], "cell_size": 1.0},
                 "route": {"cells": [[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0]]},
                 "vehicle": {"v_max": 2.0}, "controller": {"kind": "pd"}, "run": {"duration": 20.0},
                 "plant": {"fmu": str(Path(__file__).parents[1] / "build/fmu/double_integrator.fmu")}}
    run = api.fly(overshoot, link="inproc", out=tmp_path)
    assert run.metrics["status"] == "collision"
    assert run.metrics["collided"] is True
