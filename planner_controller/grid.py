"""Grid geometry: cells, the points in them, their neighbours and their fine cells.

Sources: `shared/MATH.md`, "Conventions"; thesis section 5.3 (refined cells).

A cell (i, j, k) of size h (m) spans [i*h, (i+1)*h) x [j*h, (j+1)*h) x [k*h, (k+1)*h). Two cells are
neighbours when they share a facet (the 6 steps of FACE_STEPS). A coarse cell refined R times is split into
R^3 fine cells of size h/R; fine cell (a, b, c) of the refined grid lies in coarse cell (a // R, b // R, c // R).

Both sides import this module: the planning side (environment, receding horizon, fine resolver, planner)
and the control side (vector fields, controller, the loop). It imports nothing of the package.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from itertools import product as cartesian

import numpy as np
from numpy.typing import ArrayLike, NDArray

Cell = tuple[int, int, int]
FloatArray = NDArray[np.float64]

FACE_STEPS: tuple[Cell, ...] = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))


class GridError(ValueError):
    """A cell size that is not a positive length, or a point that is not finite (vector_field's errors derive
    from it: `vector_field.VectorFieldError` is this class)."""


def check_positive(name: str, value: float) -> float:
    """`value` as a float, or GridError when it is not a finite number > 0."""
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise GridError(f"{name} must be a finite number > 0, got {value!r}")
    return value


def cell_of(point: ArrayLike, h: float = 1.0) -> Cell:
    """The cell (i, j, k) that contains a point (m), for cells of size h (m): i = floor(x / h), etc."""
    if not (type(h) is float and 0.0 < h < math.inf):  # the common case checked here, without a call
        h = check_positive("h", h)
    x, y, z = point  # type: ignore[misc]
    try:
        return (math.floor(x / h), math.floor(y / h), math.floor(z / h))
    except (ValueError, OverflowError) as exc:
        raise GridError(f"point {point!r} is not finite") from exc


def cell_center(cell: Sequence[int], h: float = 1.0) -> FloatArray:
    """The centre ((i + 1/2) h, (j + 1/2) h, (k + 1/2) h) of a cell, in m."""
    h = check_positive("h", h)
    return (np.asarray(cell, dtype=float) + 0.5) * h


def add(cell: Cell, step: Cell) -> Cell:
    """The cell `cell + step`."""
    return (cell[0] + step[0], cell[1] + step[1], cell[2] + step[2])


def manhattan(a: Cell, b: Cell) -> int:
    """|a - b|_1 in cells (the heuristic of Ulusoy & Belta 2014)."""
    return abs(a[0] - b[0]) + abs(a[1] - b[1]) + abs(a[2] - b[2])


def coarse_of(fine: Cell, refinement: int) -> Cell:
    """The coarse cell that contains a fine cell."""
    return (fine[0] // refinement, fine[1] // refinement, fine[2] // refinement)


def fine_cells_of(cell: Cell, refinement: int) -> list[Cell]:
    """The R^3 fine cells of a coarse cell."""
    r = refinement
    return [(cell[0] * r + a, cell[1] * r + b, cell[2] * r + c) for a, b, c in cartesian(range(r), repeat=3)]


def fine_index(point: Sequence[float], cell: Cell, h: float, refinement: int) -> Cell:
    """The fine cell of a point (m) inside coarse cell `cell` (size h), indexed inside that cell (0..R-1 on each
    axis for a point in the cell)."""
    fine = h / refinement
    i, j, k = (int(np.floor((p - c * h) / fine)) for p, c in zip(point, cell, strict=True))
    return (i, j, k)
