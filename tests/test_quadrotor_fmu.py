"""The quadrotor FMU's physics and control against shared/MATH.md, through the plant wrapper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from plant_fmu.plant import InitialState, Plant

DT = 0.005  # s, the control tick
G = 9.81  # m/s^2
IXX, L, K2, W2 = 0.082, 0.315, -80.0, 414.51  # MATH.md defaults


def fly(plant: Plant, accel, seconds: float, dt: float = DT, yaw: float = 0.0, start: float = 0.0):
    """Step the plant with a constant command; return the states after each step."""
    steps = round(seconds / dt)
    return [plant.step(start + n * dt, dt, accel, yaw) for n in range(steps)]


@pytest.fixture
def quad(quadrotor_fmu):
    with Plant(quadrotor_fmu) as plant:
        plant.reset(initial=InitialState(pos=(1.0, 2.0, 3.0)))
        yield plant


def test_hover_drifts_less_than_a_micrometre_in_10_s(quad):
    states = fly(quad, (0.0, 0.0, 0.0), 10.0)
    drift = max(np.linalg.norm(np.subtract(s.pos, (1.0, 2.0, 3.0))) for s in states)
    assert drift < 1e-6
    assert states[-1].thrust == pytest.approx(4.0 * G)


def test_zero_thrust_command_falls_freely(quad):
    states = fly(quad, (0.0, 0.0, -G), 2.0)
    for s in states:
        assert s.pos[2] == pytest.approx(3.0 - G * s.t**2 / 2, abs=1e-6)
        assert s.thrust == 0.0
    assert states[-1].pos[:2] == pytest.approx((1.0, 2.0), abs=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_positive_command_moves_positive(quad, axis):
    accel = [0.0, 0.0, 0.0]
    accel[axis] = 0.5
    end = fly(quad, accel, 1.0)[-1]
    moved = np.subtract(end.pos, (1.0, 2.0, 3.0))
    assert moved[axis] > 0.1
    others = [moved[i] for i in range(3) if i != axis]
    assert max(abs(o) for o in others) < 1e-9


def test_roll_sign_follows_math_md(quad):
    """phi_des = atan2(-ay, az + g): a positive ay needs a negative roll."""
    end = fly(quad, (0.0, 1.0, 0.0), 0.3)[-1]
    phi, theta, _ = end.att
    assert phi == pytest.approx(math.atan2(-1.0, G), abs=1e-4)
    assert phi < 0.0
    assert abs(theta) < 1e-9


def test_pitch_sign_follows_math_md(quad):
    end = fly(quad, (1.0, 0.0, 0.0), 0.3)[-1]
    assert end.att[1] == pytest.approx(math.atan2(1.0, G), abs=1e-4)


def test_constant_command_is_reached_within_one_percent(quad):
    accel = np.array([1.0, -0.5, 0.3])
    states = fly(quad, accel, 1.0)
    for prev, cur in zip(states, states[1:], strict=False):
        if cur.t < 0.5:
            continue
        measured = (np.array(cur.vel) - np.array(prev.vel)) / DT
        assert np.linalg.norm(measured - accel) <= 0.01 * np.linalg.norm(accel)


def roll_step(plant: Plant, degrees: float, seconds: float, dt: float = 0.001):
    """A roll request of `degrees`, made through the acceleration command ay = -g tan(phi)."""
    ay = -G * math.tan(math.radians(degrees))
    states = fly(plant, (0.0, ay, 0.0), seconds, dt=dt)
    t = np.array([s.t for s in states])
    phi = np.degrees([s.att[0] for s in states])
    return t, phi


def test_roll_step_settles_within_015_s_without_overshoot(quad):
    t, phi = roll_step(quad, 10.0, 0.5)
    outside = np.nonzero(np.abs(phi - 10.0) > 0.02 * 10.0)[0]
    settling = t[outside[-1]]  # the last instant outside the 2 % band
    assert settling <= 0.15
    assert phi.max() <= 10.0 * 1.01


def test_roll_step_matches_the_closed_loop_model(quad):
    """F(s) = 1 / ((Ixx/(L w2)) s^2 - (K2 Ixx/(L w2)) s + 1), MATH.md "Feedback-linearized attitude control"."""
    t, phi = roll_step(quad, 10.0, 0.3)
    a = IXX / (L * W2)
    model = signal.lti([1.0], [a, -K2 * a, 1.0])
    _, expected = signal.step(model, T=np.concatenate(([0.0], t)))  # the step is applied at t = 0
    expected = expected[1:]
    assert np.max(np.abs(phi - 10.0 * expected)) <= 0.02 * 10.0


def test_yaw_command_is_tracked_without_moving(quad):
    yaw = math.radians(30.0)
    states = fly(quad, (0.0, 0.0, 0.0), 2.0, yaw=yaw)
    assert states[-1].att[2] == pytest.approx(yaw, abs=math.radians(0.1))
    drift = max(np.linalg.norm(np.subtract(s.pos, (1.0, 2.0, 3.0))) for s in states)
    assert drift < 1e-3


def test_yawed_vehicle_still_accelerates_along_the_world_axes(quad):
    """f' = Rz(-psi) f: the command is in the world frame whatever the heading."""
    yaw = math.radians(60.0)
    fly(quad, (0.0, 0.0, 0.0), 1.0, yaw=yaw)
    states = fly(quad, (1.0, 0.0, 0.0), 1.0, yaw=yaw, start=1.0)
    moved = np.subtract(states[-1].pos, states[0].pos)
    assert moved[0] > 0.3
    assert abs(moved[1]) < 0.02 * moved[0]


def test_tilt_and_thrust_limits_hold(quad):
    states = fly(quad, (30.0, 0.0, 30.0), 1.0)
    tilt_max = math.radians(35.0)
    assert max(abs(s.att[1]) for s in states) <= tilt_max + 1e-3
    assert max(s.thrust for s in states) <= 2.0 * 4.0 * G + 1e-9
