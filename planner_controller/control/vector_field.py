"""Multi-affine vector fields on grid cells, and routes flown with them.

Sources: Belta & Habets 2006 (multi-affine fields on rectangles); thesis section 2.3; `shared/MATH.md`,
sections "Conventions" and "Multi-affine vector fields on cells".

A cell (i, j, k) of size h spans [i*h, (i+1)*h) x [j*h, (j+1)*h) x [k*h, (k+1)*h) (grid.py: the geometry
the planner and the controller share). Each field here is the multi-affine interpolation of velocities chosen
at the cell's 8 vertices, written in closed form, so that
evaluating it is a few numpy operations on a 3-vector and never a loop over vertices:

- exit field toward facet s*e_i: f(z) = s*v_e*e_i - kappa * sum_{j != i} 2(z_j - c_j)/h * e_j
  (vertex velocities s*v_e*e_i + kappa * sum_{j != i} sigma_j*e_j, sigma_j = +1 on the lower face, -1 on
  the upper one);
- hover field: f(z) = -(v_max/sqrt(3)) * 2(z - c)/h (vertex velocities point at the centre).

Outside its cell a field is evaluated at the projection of z onto the closed cell (each normalised offset
2(z_j - c_j)/h is clipped to [-1, 1]). Inside the cell this changes nothing; outside it keeps |f| <= v_max
and keeps pulling z back toward the cell's centre line, so a point that is momentarily off its cell (a new
route, a rounding at a facet) never gets an out-of-bounds velocity.

Two forms of the same formula: `exit_field` and `hover_field` take numpy arrays of points, (3,) or (n, 3);
a `Route` keeps one `CellField` of plain floats per position, which the 200 Hz tick evaluates at one point
without allocating an array (numpy's per-call cost is several times the arithmetic of a 3-vector). Both
do the same IEEE operations in the same order, so they give the same numbers, bit for bit.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from planner_controller.grid import Cell, FloatArray, GridError, cell_center, cell_of
from planner_controller.grid import check_positive as _check_positive

Vec3 = tuple[float, float, float]  # a world-frame 3-vector as plain floats (the 200 Hz tick's form)

_SQRT3 = math.sqrt(3.0)


VectorFieldError = GridError  # the base of this module's errors, and of grid.py's (cell_of, cell_center)


class FieldGainError(VectorFieldError):
    """Field parameters that would break |f| <= v_max or the exit guarantee."""


class RouteError(VectorFieldError):
    """A route that is not a sequence of face-adjacent cells, or a malformed cell."""


class OffRouteError(RouteError):
    """A point whose cell is not on the route, where the route has no field to give."""


class Facet(NamedTuple):
    """A facet of a cell: the one with outward normal sign * e_axis."""

    axis: int  # 0 = x, 1 = y, 2 = z
    sign: int  # +1 (upper facet) or -1 (lower facet)


@dataclass(frozen=True)
class FieldGains:
    """Speeds of the exit field as fractions of v_max (MATH.md, "Multi-affine vector fields on cells").

    The vertex velocity of the exit field has norm sqrt(v_e^2 + 2 kappa^2), and the interpolated field is a
    convex combination of vertex velocities, so exit_ratio^2 + 2 side_ratio^2 <= 1 gives |f| <= v_max in
    the whole cell.
    """

    exit_ratio: float = 0.8  # v_e / v_max: constant speed along the exit normal
    side_ratio: float = 0.42  # kappa / v_max: inward speed at each side facet (makes side facets repel)

    def __post_init__(self) -> None:
        for name in ("exit_ratio", "side_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise FieldGainError(f"{name} must be a finite number > 0, got {value!r}")
        norm_sq = self.exit_ratio**2 + 2.0 * self.side_ratio**2
        if norm_sq > 1.0:
            raise FieldGainError(
                f"exit_ratio^2 + 2*side_ratio^2 must be <= 1 so that |v| <= v_max, got {norm_sq:.6g} "
                f"(exit_ratio={self.exit_ratio}, side_ratio={self.side_ratio})"
            )


DEFAULT_GAINS = FieldGains()


def exit_facet(cell: Sequence[int], next_cell: Sequence[int]) -> Facet:
    """The facet of `cell` shared with the face-adjacent `next_cell`.

    Raises RouteError if the two cells do not share a facet (equal, diagonal or farther apart).
    """
    steps = [int(b) - int(a) for a, b in zip(cell, next_cell, strict=True)]
    moved = [axis for axis, step in enumerate(steps) if step != 0]
    if len(moved) != 1 or abs(steps[moved[0]]) != 1:
        raise RouteError(f"cells {tuple(cell)} and {tuple(next_cell)} are not face-adjacent")
    axis = moved[0]
    return Facet(axis, steps[axis])


def _exit_terms(facet: Facet, v_max: float, gains: FieldGains) -> tuple[FloatArray, FloatArray]:
    """(gain, bias) with f = bias - gain * offset for the exit field through `facet`."""
    gain = np.full(3, gains.side_ratio * v_max)
    gain[facet.axis] = 0.0
    bias = np.zeros(3)
    bias[facet.axis] = facet.sign * gains.exit_ratio * v_max
    return gain, bias


def _hover_terms(v_max: float) -> tuple[FloatArray, FloatArray]:
    """(gain, bias) with f = bias - gain * offset for the hover field."""
    return np.full(3, v_max / _SQRT3), np.zeros(3)


def _affine_cell_field(z: ArrayLike, centre: FloatArray, gain: FloatArray, bias: FloatArray, h: float) -> FloatArray:
    """f(z) = bias - gain * clip(2 (z - c) / h, -1, 1), component-wise; z may be (3,) or (n, 3)."""
    offset = np.clip((np.asarray(z, dtype=float) - centre) * (2.0 / h), -1.0, 1.0)
    return bias - gain * offset


class CellField(NamedTuple):
    """The field of one route position in plain floats: f_j = bias_j - gain_j clip(2 (z_j - c_j) / h, -1, 1).

    The form `_affine_cell_field` evaluates with numpy, for one point and without an array: what the 200 Hz
    tick calls (see the module docstring).
    """

    centre: Vec3  # m, c
    gain: Vec3  # m/s
    bias: Vec3  # m/s
    scale: float  # 1/m, 2 / h

    def velocity(self, z: Sequence[float]) -> Vec3:
        """Velocity (m/s) at one point z (m)."""
        (cx, cy, cz), (gx, gy, gz), (bx, by, bz), scale = self
        x, y, w = z
        # Each offset clipped to [-1, 1] as np.clip does (NaN stays NaN), in the expression: no call per axis
        sx, sy, sw = (x - cx) * scale, (y - cy) * scale, (w - cz) * scale
        return (bx - gx * (-1.0 if sx < -1.0 else 1.0 if sx > 1.0 else sx),
                by - gy * (-1.0 if sy < -1.0 else 1.0 if sy > 1.0 else sy),
                bz - gz * (-1.0 if sw < -1.0 else 1.0 if sw > 1.0 else sw))


def exit_field(
    z: ArrayLike,
    cell: Sequence[int],
    facet: Facet,
    h: float,
    v_max: float,
    gains: FieldGains = DEFAULT_GAINS,
) -> FloatArray:
    """Velocity (m/s) at z (m) of the exit field of `cell` through `facet`.

    f(z) = s v_e e_i - kappa sum_{j != i} 2(z_j - c_j)/h e_j with v_e = exit_ratio v_max and
    kappa = side_ratio v_max (MATH.md; Belta & Habets 2006). |f| <= v_max; every trajectory started in the
    cell leaves it through `facet`, in time at most h / v_e, and no other facet is ever crossed.
    z may be one point (3,) or an array of points (n, 3).
    """
    h = _check_positive("h", h)
    v_max = _check_positive("v_max", v_max)
    facet = Facet(int(facet[0]), int(facet[1]))
    if facet.axis not in (0, 1, 2) or facet.sign not in (-1, 1):
        raise VectorFieldError(f"facet must have axis in 0..2 and sign +-1, got {tuple(facet)}")
    gain, bias = _exit_terms(facet, v_max, gains)
    return _affine_cell_field(z, cell_center(cell, h), gain, bias, h)


def hover_field(z: ArrayLike, cell: Sequence[int], h: float, v_max: float) -> FloatArray:
    """Velocity (m/s) at z (m) of the hover field of `cell`: f(z) = -(v_max / sqrt(3)) 2(z - c)/h.

    Every facet is entered (inward velocity), so the cell is invariant, and z converges to the centre c
    exponentially with rate 2 v_max / (sqrt(3) h) (MATH.md). |f| <= v_max, reached at the vertices.
    z may be one point (3,) or an array of points (n, 3).
    """
    h = _check_positive("h", h)
    v_max = _check_positive("v_max", v_max)
    gain, bias = _hover_terms(v_max)
    return _affine_cell_field(z, cell_center(cell, h), gain, bias, h)


def _vec3(values: ArrayLike) -> Vec3:
    x, y, z = np.asarray(values, dtype=float).tolist()
    return (x, y, z)


def _as_cell(position: int, cell: object) -> Cell:
    if not isinstance(cell, Sequence | np.ndarray) or isinstance(cell, str) or len(cell) != 3:
        raise RouteError(f"route cell {position} must be three integers (i, j, k), got {cell!r}")
    for index in cell:
        if isinstance(index, bool) or not isinstance(index, int | np.integer):
            raise RouteError(f"route cell {position} must be three integers (i, j, k), got {cell!r}")
    return (int(cell[0]), int(cell[1]), int(cell[2]))


def _parse_route(cells: Sequence[Sequence[int]]) -> tuple[tuple[Cell, ...], tuple[Facet, ...]]:
    """The route's cells as integer triples, and their exit facets; raises RouteError."""
    normalised = tuple(_as_cell(position, cell) for position, cell in enumerate(cells))
    if not normalised:
        raise RouteError("a route needs at least one cell")
    facets = []
    for position, (cell, next_cell) in enumerate(pairwise(normalised)):
        try:
            facets.append(exit_facet(cell, next_cell))
        except RouteError:
            raise RouteError(
                f"route cells {position} {cell} and {position + 1} {next_cell} are not face-adjacent"
            ) from None
    return normalised, tuple(facets)


def validate_route(cells: Sequence[Sequence[int]]) -> tuple[Facet, ...]:
    """Check that `cells` is a route and return the exit facet of each cell but the last.

    A route is a non-empty sequence of integer triples in which each cell shares a facet with the next one
    (so no cell repeats itself consecutively). Raises RouteError naming the first offending position.
    """
    return _parse_route(cells)[1]


@dataclass(frozen=True)
class Route:
    """A sequence of face-adjacent cells and the fields that fly the kinematic model Sigma_k along it.

    The field of route position n is the exit field of cells[n] toward cells[n + 1], and the hover field
    at the last position. The controller keeps a progress index: each tick it calls
    `index = route.advance(z, index)` and then `v = route.field(z, index)`.

    Off the route: if z is in a cell that is not on the route at or after the progress index, `advance`
    keeps the index, and `field` gives the field of cells[index] evaluated at the projection of z onto that
    cell (see the module docstring): bounded by v_max and pulling z back toward the cell's centre line.
    """

    cells: tuple[Cell, ...]  # route cells (i, j, k), consecutive ones face-adjacent
    v_max: float  # m/s, speed bound of Sigma_k on this route (the thesis's "velocity")
    h: float = 1.0  # m, cell size
    gains: FieldGains = DEFAULT_GAINS  # exit field speeds as fractions of v_max
    facets: tuple[Facet, ...] = field(init=False, compare=False)  # exit facet of each cell but the last
    _centres: FloatArray = field(init=False, repr=False, compare=False)  # m, (n, 3)
    _gains: FloatArray = field(init=False, repr=False, compare=False)  # m/s, (n, 3)
    _biases: FloatArray = field(init=False, repr=False, compare=False)  # m/s, (n, 3)
    _fields: tuple[CellField, ...] = field(init=False, repr=False, compare=False)  # the same, one per position
    _visits: dict[Cell, tuple[int, ...]] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        cells, facets = _parse_route(self.cells)
        v_max = _check_positive("v_max", self.v_max)
        h = _check_positive("h", self.h)
        terms = [_exit_terms(facet, v_max, self.gains) for facet in facets] + [_hover_terms(v_max)]
        visits: dict[Cell, list[int]] = {}
        for position, cell in enumerate(cells):
            visits.setdefault(cell, []).append(position)
        object.__setattr__(self, "cells", cells)
        object.__setattr__(self, "v_max", v_max)
        object.__setattr__(self, "h", h)
        centres = (np.asarray(cells, dtype=float) + 0.5) * h
        gains, biases = np.array([gain for gain, _ in terms]), np.array([bias for _, bias in terms])
        object.__setattr__(self, "facets", facets)
        object.__setattr__(self, "_centres", centres)
        object.__setattr__(self, "_gains", gains)
        object.__setattr__(self, "_biases", biases)
        object.__setattr__(self, "_fields", tuple(CellField(_vec3(c), _vec3(g), _vec3(b), 2.0 / h)
                                                  for c, g, b in zip(centres, gains, biases, strict=True)))
        object.__setattr__(self, "_visits", {cell: tuple(at) for cell, at in visits.items()})

    def __len__(self) -> int:
        return len(self.cells)

    @property
    def goal(self) -> FloatArray:
        """Centre (m) of the last cell, where the hover field brings z."""
        return self._centres[-1].copy()

    def covers(self, point: ArrayLike) -> bool:
        """Whether a point (m) lies in one of the route's cells."""
        return cell_of(point, self.h) in self._visits

    def advance(self, z: ArrayLike, index: int) -> int:
        """The progress index after z (m) moved: the first route position >= index whose cell holds z.

        If z's cell is not on the route at or after `index`, the index is kept (see the class docstring).
        """
        self._check_index(index)
        return self.advance_to(cell_of(z, self.h), index)

    def advance_to(self, cell: Cell, index: int) -> int:
        """`advance` for a z (m) in `cell`, with `index` a valid position (the tick's form: no checks)."""
        positions = self._visits.get(cell)
        if positions is None:
            return index
        at = bisect_left(positions, index)
        return positions[at] if at < len(positions) else index

    def field(self, z: ArrayLike, index: int) -> FloatArray:
        """Velocity (m/s) at z (m) of the field of route position `index` (exit, or hover at the end).

        z may be one point (3,) or an array of points (n, 3); `cell_field` is the same field for one point
        in floats."""
        self._check_index(index)
        return _affine_cell_field(z, self._centres[index], self._gains[index], self._biases[index], self.h)

    def cell_field(self, index: int) -> CellField:
        """The field of route position `index` in plain floats (`CellField`), for the 200 Hz tick."""
        self._check_index(index)
        return self._fields[index]

    def hover(self, z: ArrayLike, index: int) -> FloatArray:
        """Velocity (m/s) at z (m) of the hover field of cells[index]: the cell is invariant and z goes to its
        centre (the field of a route's last cell, used by the controller to hold a cell while it waits);
        `hover_cell_field` is the same field for one point in floats."""
        self._check_index(index)
        gain, bias = _hover_terms(self.v_max)
        return _affine_cell_field(z, self._centres[index], gain, bias, self.h)

    def hover_cell_field(self, index: int) -> CellField:
        """The hover field of cells[index] in plain floats (`CellField`), for the 200 Hz tick."""
        self._check_index(index)
        gain, bias = _hover_terms(self.v_max)
        return CellField(self._fields[index].centre, _vec3(gain), _vec3(bias), 2.0 / self.h)

    def field_at(self, z: ArrayLike) -> FloatArray:
        """Velocity (m/s) at z (m) of the field of the first route position whose cell holds z.

        Without a progress index a route that visits a cell twice is ambiguous; this takes the first visit,
        so a loop route must be flown with `advance` and `field`. Raises OffRouteError if z's cell is not
        on the route.
        """
        cell = cell_of(z, self.h)
        positions = self._visits.get(cell)
        if positions is None:
            point = tuple(float(x) for x in np.asarray(z, dtype=float))
            raise OffRouteError(f"point {point} is in cell {cell}, not on the route")
        return self.field(z, positions[0])

    def _check_index(self, index: int) -> None:
        if not 0 <= index < len(self.cells):
            raise RouteError(f"route index {index} is outside 0..{len(self.cells) - 1}")
