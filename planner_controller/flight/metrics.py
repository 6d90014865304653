"""Metrics of a run, computed from its trace: tracking error against the bound, excursions, collisions.

Pure functions on arrays; runtime.py writes what they return into metrics.json.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
from numpy.typing import NDArray

from planner_controller.grid import Cell
from planner_controller.planning.environment import Environment

FloatArray = NDArray[np.float64]

CHUNK = 4096  # points per block when measuring distances, to bound memory


def distance_to_boxes(points: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """Euclidean distance (m) from each point (N, 3) to the union of axis-aligned boxes [lo, hi] (M, 3).

    0 inside a box; +inf when there is no box.
    """
    points = np.atleast_2d(np.asarray(points, dtype=float))
    if len(lo) == 0:
        return np.full(len(points), np.inf)
    out = np.empty(len(points))
    for start in range(0, len(points), CHUNK):
        p = points[start:start + CHUNK, None, :]
        gap = np.maximum(np.maximum(lo[None] - p, p - hi[None]), 0.0)
        out[start:start + CHUNK] = np.sqrt((gap**2).sum(axis=2)).min(axis=1)
    return out


def cell_boxes(cells: Iterable[Cell], h: float) -> tuple[FloatArray, FloatArray]:
    """Corners (m) of cells of size h: lo = index * h, hi = (index + 1) * h."""
    idx = np.array(sorted(set(cells)), dtype=float).reshape(-1, 3)
    return idx * h, (idx + 1.0) * h


def obstacle_boxes(env: Environment) -> tuple[FloatArray, FloatArray]:
    """Corners (m) of every obstacle of the environment: its cells, its boxes, and the fine cells that are
    obstacles inside fine-resolution regions (the same obstacles runtime.collides checks)."""
    h = env.cell_size
    cells = list(env.obstacles)
    lo, hi = cell_boxes(cells, h) if cells else (np.empty((0, 3)), np.empty((0, 3)))
    if env.obstacle_boxes:
        blo = np.array([b.lo for b in env.obstacle_boxes], dtype=float) * h
        bhi = (np.array([b.hi for b in env.obstacle_boxes], dtype=float) + 1.0) * h
        lo, hi = np.vstack([lo, blo]), np.vstack([hi, bhi])
    for region in env.fine_regions:
        if region.obstacles:
            fine = h / region.refinement
            flo, fhi = cell_boxes(region.obstacle_cells(), fine)
            lo, hi = np.vstack([lo, flo]), np.vstack([hi, fhi])
    return lo, hi


def inside_grid(points: FloatArray, env: Environment) -> NDArray[np.bool_]:
    """Whether each point (m) lies inside the grid's bounds."""
    upper = np.array(env.shape, dtype=float) * env.cell_size
    return np.all((points >= 0.0) & (points < upper), axis=1)


def route_metrics(t: FloatArray, z: FloatArray, r: FloatArray, bound: float, env: Environment,
                  assigned: Iterable[Cell]) -> dict[str, float | bool | None]:
    """Tracking and safety metrics of one run.

    t (s, N), z and r (m, N x 3): the kinematic model and the vehicle at each tick; bound (m): the
    interface's 2 v_max / k; assigned: the cells the vehicle was meant to stay in.
    """
    if len(t) == 0:
        return {"max_tracking_error_m": None, "mean_tracking_error_m": None, "bound_m": bound,
                "bound_violated": False, "left_assigned_cells": False, "max_excursion_m": 0.0,
                "collided": False, "min_obstacle_distance_m": None}
    error = np.linalg.norm(r - z, axis=1)
    lo, hi = cell_boxes(assigned, env.cell_size)
    excursion = distance_to_boxes(r, lo, hi)
    olo, ohi = obstacle_boxes(env)
    clearance = distance_to_boxes(r, olo, ohi)
    collided = bool(np.any(clearance == 0.0) or not np.all(inside_grid(r, env)))
    return {
        "max_tracking_error_m": float(error.max()),
        "mean_tracking_error_m": float(error.mean()),
        "bound_m": float(bound),
        "bound_violated": bool(np.any(error > bound)),
        "left_assigned_cells": bool(np.any(excursion > 0.0)),
        "max_excursion_m": float(excursion.max()),
        "collided": collided,
        "min_obstacle_distance_m": float(clearance.min()) if np.isfinite(clearance.min()) else None,
    }

