"""Multi-affine vector fields and routes (MATH.md, "Multi-affine vector fields on cells")."""

import itertools
import math

import numpy as np
import pytest

from planner_controller.control.kinematic import fly, step
from planner_controller.control.vector_field import (
    DEFAULT_GAINS,
    Facet,
    FieldGainError,
    FieldGains,
    OffRouteError,
    Route,
    RouteError,
    VectorFieldError,
    cell_center,
    cell_of,
    exit_facet,
    exit_field,
    hover_field,
    validate_route,
)

CELL = (3, 1, 2)
FACETS = [Facet(axis, sign) for axis in range(3) for sign in (-1, 1)]
KINDS = [*FACETS, "hover"]


def kind_id(kind: object) -> str:
    return kind if isinstance(kind, str) else f"{'-+'[kind.sign > 0]}{'xyz'[kind.axis]}"


def field_of(kind: Facet | str, z: np.ndarray, h: float, v_max: float, gains: FieldGains = DEFAULT_GAINS):
    if kind == "hover":
        return hover_field(z, CELL, h, v_max)
    return exit_field(z, CELL, kind, h, v_max, gains)


def box(h: float) -> tuple[np.ndarray, np.ndarray]:
    lo = np.asarray(CELL, dtype=float) * h
    return lo, lo + h


def corners(h: float) -> np.ndarray:
    lo, hi = box(h)
    bits = np.array(list(itertools.product((0, 1), repeat=3)))
    return np.where(bits == 1, hi, lo)


def samples(rng: np.random.Generator, h: float, n: int) -> np.ndarray:
    """Corners of the closed cell, then n uniform points inside it."""
    lo, hi = box(h)
    return np.vstack([corners(h), rng.uniform(lo, hi, size=(n, 3))])


# --- cells ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("point", "h", "cell"),
    [
        ((3.5, 1.5, 2.5), 1.0, (3, 1, 2)),
        ((3.0, 1.999, 2.0), 1.0, (3, 1, 2)),
        ((4.0, 1.0, 2.0), 1.0, (4, 1, 2)),  # half-open: the upper facet belongs to the next cell
        ((-0.1, 0.0, 0.3), 1.0, (-1, 0, 0)),
        ((1.75, 0.25, 0.5), 0.5, (3, 0, 1)),
    ],
)
def test_cell_of(point, h, cell):
    assert cell_of(point, h) == cell
    assert all(isinstance(index, int) for index in cell_of(point, h))


@pytest.mark.parametrize("h", [1.0, 0.5, 2.0])
def test_cell_center_is_in_its_cell_at_half_a_cell(h):
    centre = cell_center(CELL, h)
    np.testing.assert_allclose(centre, (np.asarray(CELL) + 0.5) * h)
    assert cell_of(centre, h) == CELL


@pytest.mark.parametrize("point", [(np.nan, 0.0, 0.0), (0.0, np.inf, 0.0)])
def test_cell_of_rejects_non_finite_points(point):
    with pytest.raises(VectorFieldError):
        cell_of(point)


# --- the fields, pointwise -----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", KINDS, ids=kind_id)
@pytest.mark.parametrize(("h", "v_max"), [(1.0, 0.3), (1.0, 1.4), (0.5, 0.9)])
def test_speed_is_bounded_by_v_max_at_10000_random_points(kind, h, v_max):
    rng = np.random.default_rng(1234)
    z = samples(rng, h, 10_000)
    speed = np.linalg.norm(field_of(kind, z, h, v_max), axis=1)
    assert speed.max() <= v_max * (1 + 1e-12)
    # The bound is nearly reached at the vertices: sqrt(0.8^2 + 2 * 0.42^2) = 0.9964 for exit, 1 for hover.
    assert speed.max() >= 0.99 * v_max


@pytest.mark.parametrize("kind", KINDS, ids=kind_id)
def test_speed_stays_bounded_off_the_cell(kind):
    # Off its cell a field is evaluated at the projection of z onto the cell.
    rng = np.random.default_rng(99)
    lo, hi = box(1.0)
    z = rng.uniform(lo - 3.0, hi + 3.0, size=(10_000, 3))
    speed = np.linalg.norm(field_of(kind, z, 1.0, 0.6), axis=1)
    assert speed.max() <= 0.6 * (1 + 1e-12)
    projected = np.clip(z, lo, hi)
    np.testing.assert_allclose(field_of(kind, z, 1.0, 0.6), field_of(kind, projected, 1.0, 0.6))


def vertex_velocities(kind: Facet | str, h: float, v_max: float) -> np.ndarray:
    """MATH.md's vertex velocities, in the order of corners()."""
    centre = cell_center(CELL, h)
    sigma_out = np.sign(corners(h) - centre)  # +1 on the upper face of each axis, -1 on the lower
    if kind == "hover":
        return -(v_max / math.sqrt(3)) * sigma_out
    u = DEFAULT_GAINS.side_ratio * v_max * -sigma_out
    u[:, kind.axis] = kind.sign * DEFAULT_GAINS.exit_ratio * v_max
    return u


@pytest.mark.parametrize("kind", KINDS, ids=kind_id)
def test_closed_form_is_the_multi_affine_interpolation_of_vertex_velocities(kind):
    # Thesis section 2.3: f(x) = sum over vertices of prod_k weight_k * f(vertex).
    h, v_max = 0.5, 1.2
    lo, hi = box(h)
    velocities = vertex_velocities(kind, h, v_max)
    assert np.linalg.norm(velocities, axis=1).max() <= v_max * (1 + 1e-12)
    rng = np.random.default_rng(7)
    z = rng.uniform(lo, hi, size=(500, 3))
    interpolated = np.zeros_like(z)
    for bits, velocity in zip(itertools.product((0, 1), repeat=3), velocities, strict=True):
        weight = np.ones(len(z))
        for axis, bit in enumerate(bits):
            up = (z[:, axis] - lo[axis]) / h
            weight *= up if bit else 1.0 - up
        interpolated += weight[:, None] * velocity
    np.testing.assert_allclose(field_of(kind, z, h, v_max), interpolated, atol=1e-12)


def facet_points(rng: np.random.Generator, facet: Facet, h: float, n: int = 200) -> np.ndarray:
    """n random points on a facet of CELL, and its 4 corners."""
    lo, hi = box(h)
    points = np.vstack([rng.uniform(lo, hi, size=(n, 3)), corners(h)])
    points[:, facet.axis] = hi[facet.axis] if facet.sign > 0 else lo[facet.axis]
    return points


@pytest.mark.parametrize("exit", FACETS, ids=kind_id)
def test_side_facets_repel_and_only_the_exit_facet_is_crossed_outward(exit):
    h, v_max = 1.0, 0.9
    rng = np.random.default_rng(5)
    kappa, v_e = DEFAULT_GAINS.side_ratio * v_max, DEFAULT_GAINS.exit_ratio * v_max
    for facet in FACETS:
        points = facet_points(rng, facet, h)
        outward = facet.sign * exit_field(points, CELL, exit, h, v_max)[:, facet.axis]
        if facet == exit:
            np.testing.assert_allclose(outward, v_e)
        elif facet.axis == exit.axis:  # the entry facet
            np.testing.assert_allclose(outward, -v_e)
        else:  # a side facet: pushed inward at speed kappa, so z never slides along it
            assert np.all(outward <= 0.0)
            np.testing.assert_allclose(outward, -kappa)


def test_hover_field_points_into_every_facet():
    h, v_max = 1.0, 0.9
    rng = np.random.default_rng(6)
    for facet in FACETS:
        points = facet_points(rng, facet, h)
        outward = facet.sign * hover_field(points, CELL, h, v_max)[:, facet.axis]
        np.testing.assert_allclose(outward, -v_max / math.sqrt(3))


# --- the fields, flown ---------------------------------------------------------------------------------


@pytest.mark.parametrize("exit", FACETS, ids=kind_id)
@pytest.mark.parametrize(("h", "v_max"), [(1.0, 0.6), (0.5, 1.4)])
def test_exit_field_leaves_through_its_facet_within_h_over_v_e(exit, h, v_max):
    dt = 1e-3 * h / v_max
    v_e = DEFAULT_GAINS.exit_ratio * v_max
    lo, hi = box(h)
    rng = np.random.default_rng(11)
    z = samples(rng, h, 300)
    entry_distance = (hi - z if exit.sign > 0 else z - lo)[:, exit.axis]
    exit_time = np.full(len(z), np.nan)
    n_max = int(math.ceil(h / v_e / dt)) + 2
    for n in range(1, n_max + 1):
        inside = np.isnan(exit_time)
        z[inside] = step(z[inside], exit_field(z[inside], CELL, exit, h, v_max), dt)
        out_below, out_above = z < lo, z > hi
        left = inside & (out_below | out_above).any(axis=1)
        # The only facet ever crossed is the exit facet.
        expected_above = exit.sign > 0
        wrong = out_below if expected_above else out_above
        assert not wrong[left].any()
        others = [axis for axis in range(3) if axis != exit.axis]
        assert not (out_below | out_above)[left][:, others].any()
        exit_time[left] = n * dt
        if not np.isnan(exit_time).any():
            break
    assert not np.isnan(exit_time).any(), "some trajectories never left the cell"
    assert exit_time.max() <= (h / v_e + dt) * (1 + 1e-9)
    # Speed along the exit normal is exactly v_e: each exit time is its distance over v_e.
    np.testing.assert_allclose(exit_time, entry_distance / v_e, atol=1.01 * dt)
    assert exit_time.max() >= h / v_e - dt  # corners on the entry facet take the whole h / v_e


@pytest.mark.parametrize(("h", "v_max"), [(1.0, 1.0), (0.5, 0.4)])
def test_hover_field_keeps_the_cell_invariant_and_converges_to_the_centre(h, v_max):
    dt = 1e-3 * h / v_max
    rate = 2 * v_max / (math.sqrt(3) * h)
    lo, hi = box(h)
    centre = cell_center(CELL, h)
    rng = np.random.default_rng(12)
    z = samples(rng, h, 300)
    distance0 = np.linalg.norm(z - centre, axis=1)
    previous = distance0
    n_steps = int(math.ceil(14 / rate / dt))
    for _ in range(n_steps):
        z = step(z, hover_field(z, CELL, h, v_max), dt)
        assert np.all((z >= lo) & (z <= hi))
        distance = np.linalg.norm(z - centre, axis=1)
        assert np.all(distance <= previous)
        previous = distance
    # Explicit Euler contracts by (1 - rate*dt) per step: exponential convergence at `rate`.
    np.testing.assert_allclose(previous, distance0 * (1 - rate * dt) ** n_steps, rtol=1e-4)
    assert previous.max() <= 1e-5 * h


# --- field parameters ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("exit_ratio", "side_ratio"), [(0.9, 0.42), (0.8, 0.45), (1.0, 0.01), (0.0, 0.4), (0.8, 0.0), (0.8, -0.1)]
)
def test_field_gains_that_break_the_speed_bound_or_the_guarantees_are_rejected(exit_ratio, side_ratio):
    with pytest.raises(FieldGainError):
        FieldGains(exit_ratio=exit_ratio, side_ratio=side_ratio)


@pytest.mark.parametrize(("exit_ratio", "side_ratio"), [(0.6, 0.5), (0.95, 0.2), (0.5, 0.6)])
def test_overridden_gains_keep_the_speed_bound_and_set_the_exit_speed(exit_ratio, side_ratio):
    gains = FieldGains(exit_ratio=exit_ratio, side_ratio=side_ratio)
    v_max, exit = 0.8, Facet(1, -1)
    z = samples(np.random.default_rng(3), 1.0, 2000)
    velocity = exit_field(z, CELL, exit, 1.0, v_max, gains)
    assert np.linalg.norm(velocity, axis=1).max() <= v_max * (1 + 1e-12)
    np.testing.assert_allclose(velocity[:, 1], -exit_ratio * v_max)


@pytest.mark.parametrize(("h", "v_max"), [(0.0, 1.0), (1.0, 0.0), (-1.0, 1.0), (1.0, math.nan)])
def test_fields_reject_non_positive_h_and_v_max(h, v_max):
    with pytest.raises(VectorFieldError):
        hover_field(cell_center(CELL), CELL, h, v_max)
    with pytest.raises(VectorFieldError):
        exit_field(cell_center(CELL), CELL, Facet(0, 1), h, v_max)


# --- routes --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("facet", FACETS, ids=kind_id)
def test_exit_facet_of_each_neighbour(facet):
    neighbour = list(CELL)
    neighbour[facet.axis] += facet.sign
    assert exit_facet(CELL, tuple(neighbour)) == facet


@pytest.mark.parametrize(
    "other", [(3, 1, 2), (4, 2, 2), (5, 1, 2), (4, 2, 3), (3, 1, 0)], ids=["same", "diag", "gap", "diag3", "gap-z"]
)
def test_exit_facet_of_non_adjacent_cells_is_an_error(other):
    with pytest.raises(RouteError, match="not face-adjacent"):
        exit_facet(CELL, other)


@pytest.mark.parametrize(
    ("cells", "message"),
    [
        ([(0, 0, 0), (1, 1, 0)], "route cells 0 .* and 1 .* are not face-adjacent"),
        ([(0, 0, 0), (1, 0, 0), (1, 0, 2)], "route cells 1 .* and 2 .* are not face-adjacent"),
        ([(0, 0, 0), (1, 0, 0), (1, 0, 0)], "route cells 1 .* and 2 .* are not face-adjacent"),
        ([(0, 0, 0), (0, 0, -2)], "not face-adjacent"),
        ([], "at least one cell"),
        ([(0, 0)], "route cell 0 must be three integers"),
        ([(0, 0, 0), (1, 0, 0.5)], "route cell 1 must be three integers"),
        ([(True, 0, 0)], "route cell 0 must be three integers"),
        (["abc"], "route cell 0 must be three integers"),
    ],
)
def test_invalid_routes_are_rejected(cells, message):
    with pytest.raises(RouteError, match=message):
        validate_route(cells)
    with pytest.raises(RouteError, match=message):
        Route(cells, v_max=0.6)


def test_route_accepts_lists_and_numpy_integers():
    route = Route([[3, 1, 2], np.array([4, 1, 2])], v_max=0.6)
    assert route.cells == ((3, 1, 2), (4, 1, 2))
    assert route.facets == (Facet(0, 1),)
    assert route == Route(((3, 1, 2), (4, 1, 2)), v_max=0.6)


ROUTES = {
    "single": [(3, 1, 2)],
    "straight": [(3, 1, 2), (4, 1, 2), (5, 1, 2), (6, 1, 2)],
    "l-turn": [(3, 1, 2), (4, 1, 2), (5, 1, 2), (5, 2, 2), (5, 3, 2)],
    "reversal": [(3, 1, 2), (4, 1, 2), (3, 1, 2)],
    "spiral": [(3, 1, 2), (4, 1, 2), (4, 1, 3), (4, 2, 3), (3, 2, 3), (3, 2, 4), (3, 1, 4), (3, 1, 3)],
    "descent": [(3, 1, 2), (3, 1, 1), (3, 0, 1), (3, 0, 0), (2, 0, 0)],
    "loop": [(3, 1, 2), (4, 1, 2), (4, 2, 2), (3, 2, 2), (3, 1, 2)],
}


@pytest.mark.parametrize("name", ROUTES)
@pytest.mark.parametrize(("h", "v_max"), [(1.0, 0.6), (0.5, 1.4)])
def test_route_flown_by_the_kinematic_model_visits_its_cells_in_order_and_ends_at_the_centre(name, h, v_max):
    route = Route(ROUTES[name], v_max=v_max, h=h)
    dt = 0.005
    v_e = DEFAULT_GAINS.exit_ratio * v_max
    hover_rate = 2 * v_max / (math.sqrt(3) * h)
    duration = (len(route) - 1) * h / v_e + 12 / hover_rate
    start = cell_center(route.cells[0], h) + np.array([0.3, -0.2, 0.1]) * h
    path = fly(route, start, dt, int(math.ceil(duration / dt)))
    assert path.cells(h) == list(route.cells)
    assert path.index[-1] == len(route) - 1
    assert np.all(np.diff(path.index) >= 0)
    np.testing.assert_allclose(path.z[-1], route.goal, atol=1e-4 * h)
    assert np.linalg.norm(path.v, axis=1).max() <= v_max * (1 + 1e-12)


@pytest.mark.parametrize("name", ["l-turn", "spiral", "loop"])
def test_route_field_is_the_exit_field_toward_the_next_cell_and_hover_at_the_last(name):
    route = Route(ROUTES[name], v_max=0.9, h=0.5)
    rng = np.random.default_rng(21)
    for index, cell in enumerate(route.cells):
        lo = np.asarray(cell) * 0.5
        z = rng.uniform(lo, lo + 0.5, size=(20, 3))
        if index + 1 < len(route):
            expected = exit_field(z, cell, exit_facet(cell, route.cells[index + 1]), 0.5, 0.9)
        else:
            expected = hover_field(z, cell, 0.5, 0.9)
        np.testing.assert_array_equal(route.field(z, index), expected)
        np.testing.assert_array_equal(route.hover(z, index), hover_field(z, cell, 0.5, 0.9))


def test_route_progress_only_moves_forward_and_holds_off_the_route():
    route = Route(ROUTES["loop"], v_max=0.6)
    assert route.advance(cell_center((3, 1, 2)), 0) == 0
    assert route.advance(cell_center((4, 1, 2)), 0) == 1
    # Back in the start cell after the loop: the last position (the second visit), not the first.
    assert route.advance(cell_center((3, 1, 2)), 3) == 4
    # In a cell behind the progress index, or off the route: the index is kept.
    assert route.advance(cell_center((4, 1, 2)), 3) == 3
    assert route.advance(cell_center((9, 9, 9)), 2) == 2
    with pytest.raises(RouteError):
        route.advance(cell_center((3, 1, 2)), 5)


def test_field_off_the_route_is_bounded_and_pulls_back_toward_the_cell():
    route = Route(ROUTES["straight"], v_max=0.6)
    off = cell_center((4, 3, 2))  # two cells to the side of route position 1, which exits along +x
    velocity = route.field(off, route.advance(off, 1))
    assert np.linalg.norm(velocity) <= 0.6
    assert velocity[1] < 0  # back toward y of the route
    assert velocity[0] > 0  # still along the route


def test_field_at_picks_the_cell_of_z_and_rejects_points_off_the_route():
    route = Route(ROUTES["l-turn"], v_max=0.6)
    z = cell_center((5, 2, 2)) + 0.1
    np.testing.assert_array_equal(route.field_at(z), route.field(z, 3))
    np.testing.assert_array_equal(route.field_at(cell_center((5, 3, 2))), np.zeros(3))
    assert route.covers(z) and not route.covers(cell_center((4, 2, 2)))
    with pytest.raises(OffRouteError, match=r"cell \(4, 2, 2\)"):
        route.field_at(cell_center((4, 2, 2)))
