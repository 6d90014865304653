"""What the planner hands the control loop: a route of cells, their size, its speed bound and the planner's mode.

A plain value of the planning side, free of the control math: the loop turns it into the fields it flies
(`controller.route_of`).
"""

from __future__ import annotations

from dataclasses import dataclass

from planner_controller.grid import Cell


@dataclass(frozen=True)
class PlanUpdate:
    """A route handed from the planner to the control loop."""

    cells: tuple[Cell, ...]  # face-adjacent cells of size h; the first is the cell z is in
    h: float  # m, size of those cells (the grid's, or a refined size for a fine-resolution route)
    v_max: float  # m/s, speed bound of Sigma_k on this route (normal, or slow in fine regions)
    mode: str  # which planner mode produced it
