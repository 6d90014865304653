"""The 200 Hz tick's float arithmetic (RouteFollower.tick and the per-tick forms of the field, the laws and
Sigma_k) against a straightforward numpy reference written from MATH.md, on seeded random routes, laws and
vehicle states: the same numbers, bit for bit, including where the clamp is within rounding of acting."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from planner_controller.control.controller import RouteFollower
from planner_controller.control.interface import AccelerationLaw, AsrInterface, PdController, clamp_norm, clamp_norm3
from planner_controller.control.kinematic import KinematicModel, SpeedLimitError
from planner_controller.control.vector_field import FieldGains, Route

DT = 0.005  # s
STEPS = ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
SEEDS = range(40)
TICKS = 150  # per seed; a new route is taken halfway


def random_route(rng: np.random.Generator, start: tuple[int, int, int], v_max: float, h: float,
                 gains: FieldGains) -> Route:
    """A random walk of face-adjacent cells from `start` (it may revisit cells: loops are routes too)."""
    cells = [start]
    for _ in range(int(rng.integers(0, 12))):
        step = STEPS[int(rng.integers(len(STEPS)))]
        nxt = tuple(c + s for c, s in zip(cells[-1], step, strict=True))
        if len(cells) < 2 or nxt != cells[-2] or rng.random() < 0.2:
            cells.append(nxt)
    return Route(tuple(cells), v_max, h, gains)


def random_law(rng: np.random.Generator) -> AccelerationLaw:
    u_max = float(rng.uniform(0.3, 6.0))
    if rng.random() < 0.5:
        return AsrInterface(alpha=float(rng.uniform(0.05, 3.0)), k=float(rng.uniform(0.2, 4.0)), u_max=u_max)
    kp, kd, kp_z, kd_z = rng.uniform(0.1, 4.0, size=4).tolist()
    return PdController(kp_xy=kp, kd_xy=kd, kp_z=kp_z, kd_z=kd_z, u_max=u_max)


class ReferenceTick:
    """The tick as MATH.md writes it, in numpy: cell of z, progress index, field, law, clamp, z + v dt."""

    def __init__(self, route: Route, law: AccelerationLaw, z0: np.ndarray):
        self.law = law
        self.z = np.array(z0, dtype=float)
        self.take(route)
        self.index = 0

    def take(self, route: Route) -> None:
        self.route = route
        self.index = self.advance(0)

    def advance(self, index: int) -> int:
        """The first route position >= index whose cell holds z; index if there is none."""
        cell = tuple(int(c) for c in np.floor(self.z / self.route.h))
        later = [n for n in range(index, len(self.route.cells)) if self.route.cells[n] == cell]
        return later[0] if later else index

    def field(self) -> np.ndarray:
        route, n = self.route, self.index
        h, v_max = route.h, route.v_max
        centre = (np.array(route.cells[n], dtype=float) + 0.5) * h
        offset = np.clip((self.z - centre) * (2.0 / h), -1.0, 1.0)
        if n == len(route.cells) - 1:  # hover: -(v_max / sqrt(3)) 2 (z - c) / h
            return -(v_max / math.sqrt(3.0)) * offset
        axis = int(np.flatnonzero(np.subtract(route.cells[n + 1], route.cells[n]))[0])
        sign = route.cells[n + 1][axis] - route.cells[n][axis]
        v = -(route.gains.side_ratio * v_max) * offset  # kappa inward on the side axes
        v[axis] = sign * route.gains.exit_ratio * v_max  # v_e along the exit normal
        return v

    def command(self, v: np.ndarray, r: np.ndarray, r_dot: np.ndarray) -> np.ndarray:
        law, z = self.law, self.z
        if isinstance(law, AsrInterface):
            gain = law.k**2 * (1.0 + law.alpha) / (4.0 * law.alpha)
            u = (0.5 * law.k) * v - gain * (r - z) - law.k * r_dot
        else:
            kp = np.array([law.kp_xy, law.kp_xy, law.kp_z])
            kd = np.array([law.kd_xy, law.kd_xy, law.kd_z])
            u = kp * (z - r) + kd * (v - r_dot)
        norm = np.linalg.norm(u)
        return u * (law.u_max / norm) if norm > law.u_max else u

    def tick(self, r: np.ndarray, r_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        self.index = self.advance(self.index)
        z, v = self.z, self.field()
        u = self.command(v, r, r_dot)
        self.z = z + v * DT
        return z, v, u, self.index


def vehicle_state(rng: np.random.Generator, law: AccelerationLaw, z: np.ndarray, v: np.ndarray):
    """r and r_dot near z: mostly random, sometimes chosen so that |raw u_a| is within 1e-10 of u_max."""
    r = z + rng.normal(scale=0.3, size=3)
    r_dot = rng.normal(scale=0.8, size=3)
    if isinstance(law, AsrInterface) and rng.random() < 0.3:  # solve the ASR law for r_dot given u
        direction = rng.normal(size=3)
        u = direction / np.linalg.norm(direction) * law.u_max * (1.0 + rng.uniform(-1e-10, 1e-10))
        r_dot = ((0.5 * law.k) * v - law.position_gain * (r - z) - u) / law.k
    return r, r_dot


@pytest.mark.parametrize("seed", SEEDS)
def test_the_tick_gives_the_reference_s_numbers_bit_for_bit(seed):
    rng = np.random.default_rng(seed)
    h = float(rng.choice([0.25, 0.5, 1.0, 2.0]))
    v_max = float(rng.uniform(0.1, 2.0))
    exit_ratio = float(rng.uniform(0.3, 0.9))
    gains = FieldGains(exit_ratio, float(rng.uniform(0.05, math.sqrt((1.0 - exit_ratio**2) / 2.0))))
    start = tuple(int(c) for c in rng.integers(-3, 4, size=3))
    route = random_route(rng, start, v_max, h, gains)
    law = random_law(rng)
    z0 = (np.array(start, dtype=float) + rng.uniform(0.0, 1.0, size=3)) * h
    # the reference flies the route's fields alone: with random vehicle states the follower would wait for r
    # (controller.py, "Waiting for the vehicle"; tests/test_controller.py), so the wait is off here
    follower, reference = RouteFollower(route, law, DT, z0=z0, wait_limit=0.0), ReferenceTick(route, law, z0)
    clamped = 0
    for k in range(TICKS):
        if k == TICKS // 2:  # a new route from where z is now (it may not hold z's cell)
            here = tuple(int(c) for c in np.floor(reference.z / h))
            route = random_route(rng, here if rng.random() < 0.8 else start, v_max, h, gains)
            follower.set_route(route)
            reference.take(route)
        r, r_dot = vehicle_state(rng, law, reference.z, reference.field())
        as_floats = rng.random() < 0.7  # the loop passes floats; arrays must work alike
        given = (tuple(r.tolist()), tuple(r_dot.tolist())) if as_floats else (r, r_dot)
        tick = follower.tick(k * DT, *given)
        z, v, u, index = reference.tick(r, r_dot)
        assert (tick.index, tick.cell) == (index, tuple(int(c) for c in np.floor(z / h))), k
        assert tick.z == tuple(z.tolist()) and tick.v == tuple(v.tolist()), k
        assert tick.u_a == tuple(u.tolist()), k
        assert tick.error == float(np.linalg.norm(r - z))
        if as_floats:  # no numpy scalar leaks into what goes on the wire
            assert all(type(x) is float for x in (*tick.z, *tick.v, *tick.u_a))
        clamped += bool(np.linalg.norm(u) >= law.u_max * (1.0 - 1e-9))
    np.testing.assert_array_equal(follower.z, reference.z)
    assert clamped > 0 or not isinstance(law, AsrInterface)  # the boundary states were reached


def test_clamp_norm3_is_clamp_norm_on_both_sides_of_the_limit_and_on_non_finite_input():
    rng = np.random.default_rng(7)
    for _ in range(20_000):
        u_max = float(rng.uniform(0.1, 10.0))
        direction = rng.normal(size=3)
        scale = u_max * (1.0 + rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-17.0, 0.5))
        u = direction / np.linalg.norm(direction) * scale
        assert clamp_norm3(*u.tolist(), u_max) == tuple(clamp_norm(u, u_max).tolist())
    for bad in ((math.nan, 0.0, 0.0), (math.inf, 1.0, 0.0), (-math.inf, 0.0, math.nan)):
        with np.errstate(invalid="ignore"):  # inf * 0: clamp_norm's own NaN
            np.testing.assert_array_equal(clamp_norm3(*bad, 4.0), clamp_norm(bad, 4.0))


class PurePosition(AccelerationLaw):
    """A law written only as raw_command (as a plugin may be): u_a = 2 (z - r)."""

    name = "pure_position"
    u_max = 1.5

    def raw_command(self, v, z, r, r_dot):
        return 2.0 * (np.asarray(z, dtype=float) - np.asarray(r, dtype=float))


def test_a_law_without_a_float_form_ticks_through_its_command():
    rng = np.random.default_rng(3)
    law = PurePosition()
    for _ in range(200):
        v, z, r, r_dot = (tuple(rng.normal(size=3).tolist()) for _ in range(4))
        u = law.tick_command(v, z, r, r_dot)
        assert u == tuple(law.command(v, z, r, r_dot).tolist())
        assert all(type(x) is float for x in u)


def test_tick_step_is_step_and_rejects_a_speed_above_v_max():
    rng = np.random.default_rng(5)
    model = KinematicModel(v_max=0.8)
    for _ in range(1000):
        z = rng.normal(scale=5.0, size=3)
        v = rng.normal(size=3)
        v *= rng.uniform(0.0, 0.8) / np.linalg.norm(v)
        assert model.tick_step(tuple(z.tolist()), tuple(v.tolist()), DT) == tuple(model.step(z, v, DT).tolist())
    with pytest.raises(SpeedLimitError):
        model.tick_step((0.0, 0.0, 0.0), (0.8, 0.01, 0.0), DT)


@pytest.mark.parametrize("dt", [0.0, -0.005, math.inf, math.nan])
def test_a_follower_refuses_a_step_that_is_not_a_finite_positive_time(dt):
    route = Route(((0, 0, 0), (1, 0, 0)), 0.5)
    with pytest.raises(ValueError, match="dt"):
        RouteFollower(route, AsrInterface(), dt)


def test_a_follower_refuses_a_start_that_is_not_finite():
    route = Route(((0, 0, 0), (1, 0, 0)), 0.5)
    with pytest.raises(ValueError, match="z0"):
        RouteFollower(route, AsrInterface(), DT, z0=(0.5, math.nan, 0.5))


def test_a_law_that_changes_the_formula_is_not_flown_by_its_parent_s_fast_form():
    """A subclass that overrides raw_command alone: the tick goes through its command(), not the parent's
    float form (which would fly the parent's formula in its place)."""

    @dataclass(frozen=True)
    class Doubled(PdController):
        def raw_command(self, v, z, r, r_dot):
            return 2.0 * super().raw_command(v, z, r, r_dot)

    law, plain = Doubled(u_max=100.0), PdController(u_max=100.0)
    v, z, r, r_dot = (0.3, -0.2, 0.1), (1.0, 2.0, 3.0), (1.2, 1.9, 2.5), (0.0, 0.4, -0.1)
    assert law.tick_command(v, z, r, r_dot) == tuple(law.command(v, z, r, r_dot).tolist())
    assert law.tick_command(v, z, r, r_dot) == tuple(2.0 * x for x in plain.tick_command(v, z, r, r_dot))
