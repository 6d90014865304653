"""The control step's wait for the vehicle (controller.py, "Waiting for the vehicle"): z leaves a route cell only
while r is in it or in the cell z enters, the cells z passes are the route's, a wait ends by the limit, and the
rule keeps the vehicle off the corner that random world 1306 hit (a reversal at the end of a one-cell dead end,
then a turn).

The vehicle here is the double integrator r'' = u_a, stepped exactly for u_a held over a tick (the plant of
the double-integrator FMU, without the FMU).
"""

from __future__ import annotations

import numpy as np
import pytest

from planner_controller.control.controller import WAIT_LIMIT_S, RouteFollower
from planner_controller.control.interface import AsrInterface, PdController
from planner_controller.control.kinematic import fly
from planner_controller.control.vector_field import Route
from planner_controller.grid import cell_center, cell_of

DT = 0.005  # s, the controller's tick
PLANNER_TICKS = 20  # ticks between two planner turns (10 Hz)


def _fly(follower: RouteFollower, r: np.ndarray, seconds: float, then=None, move_r: bool = True):
    """Tick the follower with r on the double integrator (or held where it is); `then(t, z, r)` may hand a new
    route at the planner's rate. Returns the (z cell, r cell, waiting) of every tick and the r positions."""
    r, r_dot = np.array(r, dtype=float), np.zeros(3)
    rows, rs = [], []
    for n in range(int(round(seconds / DT))):
        t = n * DT
        if then is not None and n % PLANNER_TICKS == 0:
            route = then(t, follower.z, r)
            if route is not None:
                follower.set_route(route)
        tick = follower.tick(t, r, r_dot)
        rows.append((tick.cell, cell_of(r), follower.waiting))
        rs.append(r.copy())
        if move_r:
            u_a = np.array(tick.u_a)
            r, r_dot = r + r_dot * DT + 0.5 * u_a * DT**2, r_dot + u_a * DT
    return rows, np.array(rs)


L_ROUTE = ((0, 0, 0), (1, 0, 0), (2, 0, 0), (2, 1, 0), (2, 2, 0), (1, 2, 0))


@pytest.mark.parametrize("law", [AsrInterface(), PdController()], ids=["asr", "pd"])
def test_z_leaves_a_cell_only_with_the_vehicle_in_it(law):
    follower = RouteFollower(Route(L_ROUTE, 1.0), law, DT)
    rows, _ = _fly(follower, cell_center(L_ROUTE[0]), 12.0)
    crossings = [(a, b, r) for (a, r, _), (b, _, _) in zip(rows, rows[1:], strict=False) if a != b]
    assert [b for _, b, _ in crossings] == list(L_ROUTE[1:])
    assert all(r in (a, b) for a, b, r in crossings), crossings


def test_the_wait_changes_the_time_in_a_cell_not_the_cells():
    """With r held two cells behind, z passes the route's cells in order as Sigma_k alone does, only later."""
    route = Route(L_ROUTE, 1.0)
    alone = fly(route, cell_center(L_ROUTE[0]), DT, int(12.0 / DT)).cells(1.0)
    follower = RouteFollower(route, AsrInterface(), DT, wait_limit=1.0)
    rows, _ = _fly(follower, cell_center((-5, 0, 0)), 12.0, move_r=False)
    cells = [c for i, (c, _, _) in enumerate(rows) if i == 0 or c != rows[i - 1][0]]
    assert cells == alone == list(L_ROUTE)
    assert follower.waits == len(L_ROUTE) - 1  # once in every cell but the last, which hovers anyway
    assert follower.wait_time == pytest.approx((len(L_ROUTE) - 1) * 1.0, abs=2 * DT)


def test_a_wait_lasts_at_most_its_limit_and_zero_never_waits():
    for limit in (0.0, 0.5, WAIT_LIMIT_S):
        follower = RouteFollower(Route(L_ROUTE, 1.0), AsrInterface(), DT, wait_limit=limit)
        rows, _ = _fly(follower, cell_center((-5, 0, 0)), limit + 2.0, move_r=False)
        left = next(i for i, (c, _, _) in enumerate(rows) if c != L_ROUTE[0]) * DT
        # Sigma_k alone leaves the first cell in (h / 2) / v_e = 0.625 s; the wait adds its limit, and the way
        # back from where the hover field took z, at most half a cell
        if limit == 0.0:
            assert left == pytest.approx(0.625, abs=2 * DT)
        else:
            assert 0.625 + limit < left <= 2 * 0.625 + limit + 2 * DT, limit
        assert follower.waits == (limit > 0)


def test_a_vehicle_ahead_in_the_cell_z_enters_is_no_reason_to_wait():
    follower = RouteFollower(Route(L_ROUTE, 1.0), AsrInterface(), DT)
    rows, _ = _fly(follower, cell_center(L_ROUTE[1]), 1.0, move_r=False)
    assert follower.waits == 0 and rows[-1][0] == L_ROUTE[1]


def test_no_wait_in_steady_flight_along_a_straight_route():
    route = Route(tuple((i, 0, 0) for i in range(12)), 1.4)
    follower = RouteFollower(route, AsrInterface(), DT)
    _fly(follower, cell_center((0, 0, 0)), 12.0)
    assert follower.waits == 0


# Random world 1306 (bench/random_worlds.py), the cells round the dead end it served: the corridor x = 19 (the
# grid's edge at x = 20), the corner obstacle (18, 9, 2) between the dead end's cell and the way out.
CORRIDOR_IN = ((19, 11, 2), (19, 10, 2), (19, 9, 2))
WAY_OUT = ((19, 9, 2), (19, 10, 2), (18, 10, 2), (17, 10, 2), (17, 11, 2))
CORNER = (18, 9, 2)


@pytest.mark.parametrize("wait_limit", [WAIT_LIMIT_S, 0.0], ids=["waits", "never_waits"])
def test_the_vehicle_keeps_off_the_corner_after_reversing_at_a_dead_end(wait_limit):
    """Fly in at 0.97 m/s; once z and r are both in the dead end's cell (the request served), reverse and turn.
    With the wait, r stays off the corner; without it, r crosses the corner (the failure of world 1306)."""
    follower = RouteFollower(Route(CORRIDOR_IN, 0.97), AsrInterface(), DT, wait_limit=wait_limit)
    served = []

    def planner(t, z, r):
        if not served and cell_of(z) == cell_of(r) == CORRIDOR_IN[-1]:
            served.append(t)
            return Route(WAY_OUT, 0.97)
        return None

    rows, rs = _fly(follower, cell_center(CORRIDOR_IN[0]), 12.0, then=planner)
    assert served
    crossed = CORNER in {r for _, r, _ in rows}
    assert crossed is (wait_limit == 0.0)
    if not crossed:
        assert rows[-1][0] == WAY_OUT[-1]  # and the flight went on to the end of the way out
