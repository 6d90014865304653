"""The quadrotor FMU's physics and control against shared/MATH.md, through the plant wrapper."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from plant_fmu.plant import InitialState, Plant, PlantState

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


# ---- the whole 12-state trajectory against an independent reference of MATH.md ----
#
# Every test above excites one axis at a time with Ixx = Iyy, so the gyroscopic terms and the Euler-rate
# couplings cancel or vanish there. This maneuver turns them all on: a 60 degree yaw from psi0 = -0.3 rad
# while x and y are commanded sinusoidally, with three different inertias, plus pulses that hit the tilt and
# thrust limits.

M, B_ARM, TILT_MAX = 4.0, 0.315, math.radians(35.0)  # kg, m, rad (MATH.md "Vehicle")
THRUST_MAX = 2.0 * M * G  # N
K_RATE, W_ROLL_PITCH, W_YAW = -80.0, 414.51, 237.3  # 1/s, N/rad, N m/rad
INERTIA = (0.06, 0.10, 0.16)  # kg m^2, Ixx != Iyy != Izz so that every gyroscopic term is nonzero
SUBSTEP = 0.001  # s, the FMU's RK4 sub-step
START = InitialState(pos=(1.0, 2.0, 3.0), vel=(0.5, -0.3, 0.2), yaw=-0.3)
YAW_CMD = math.radians(60.0)
MANEUVER_STEPS = 300  # 1.5 s of 5 ms ticks


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def reference_transformation(x: np.ndarray, accel) -> tuple[float, float, float]:
    """u1 (N), phi_des and theta_des (rad): MATH.md "Transformation T", f' = Rz(-psi) f with the current psi
    and u1 with the current phi, theta; x = (pos, vel, phi, theta, psi, p, q, r)."""
    phi, theta, psi = x[6:9]
    f = np.array([accel[0], accel[1], accel[2] + G])
    fx, fy, fz = rot_z(-psi) @ f
    phi_des = float(np.clip(math.atan2(-fy, fz), -TILT_MAX, TILT_MAX))
    theta_des = float(np.clip(math.atan2(fx * math.cos(phi_des), fz), -TILT_MAX, TILT_MAX))
    tilt = max(math.cos(phi) * math.cos(theta), math.cos(TILT_MAX))
    u1 = float(np.clip(M * (accel[2] + G) / tilt, 0.0, THRUST_MAX))
    return u1, phi_des, theta_des


def reference_torque(x: np.ndarray, phi_des: float, theta_des: float, yaw_cmd: float) -> np.ndarray:
    """Body torque (L u2, L u3, u4) (N m): MATH.md "Feedback-linearized attitude control"."""
    ixx, iyy, izz = INERTIA
    phi, theta, psi, p, q, r = x[6:]
    u2 = (ixx / B_ARM) * (K_RATE * p - q * r * (iyy - izz) / ixx) + W_ROLL_PITCH * (phi_des - phi)
    u3 = (iyy / B_ARM) * (K_RATE * q - p * r * (izz - ixx) / iyy) + W_ROLL_PITCH * (theta_des - theta)
    u4 = izz * (K_RATE * r - p * q * (ixx - iyy) / izz) + W_YAW * (yaw_cmd - psi)
    return np.array([B_ARM * u2, B_ARM * u3, u4])


def reference_derivatives(x: np.ndarray, accel, yaw_cmd: float) -> np.ndarray:
    """MATH.md "Plant dynamics": m r'' = -m g e3 + u1 R e3 with R = Rz(psi) Rx(phi) Ry(theta);
    I w' = tau - w x (I w); the Z-X-Y Euler-angle kinematics."""
    phi, theta, psi = x[6:9]
    omega = x[9:]
    p, q, r = omega
    u1, phi_des, theta_des = reference_transformation(x, accel)
    torque = reference_torque(x, phi_des, theta_des, yaw_cmd)
    rotation = rot_z(psi) @ rot_x(phi) @ rot_y(theta)
    acc = u1 / M * rotation[:, 2] - np.array([0.0, 0.0, G])
    inertia = np.diag(INERTIA)
    omega_dot = np.linalg.solve(inertia, torque - np.cross(omega, inertia @ omega))
    psi_dot = (-math.sin(theta) * p + math.cos(theta) * r) / math.cos(phi)
    phi_dot = math.cos(theta) * p + math.sin(theta) * r
    theta_dot = q - math.sin(phi) * psi_dot
    return np.concatenate((x[3:6], acc, (phi_dot, theta_dot, psi_dot), omega_dot))


def reference_step(x: np.ndarray, accel, yaw_cmd: float, dt: float = DT) -> np.ndarray:
    """Classical RK4 over dt in SUBSTEP sub-steps, the command held (MATH.md "Plant dynamics")."""
    h = dt / round(dt / SUBSTEP)
    for _ in range(round(dt / SUBSTEP)):
        k1 = reference_derivatives(x, accel, yaw_cmd)
        k2 = reference_derivatives(x + h / 2 * k1, accel, yaw_cmd)
        k3 = reference_derivatives(x + h / 2 * k2, accel, yaw_cmd)
        k4 = reference_derivatives(x + h * k3, accel, yaw_cmd)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def maneuver_command(t: float) -> tuple[float, float, float]:
    """Time-varying x, y commands, with a pulse past the tilt limit at 0.4..0.6 s and one past the thrust
    limit at 0.9..1.0 s (m/s^2)."""
    ax = 2.0 * math.sin(2.0 * math.pi * 0.8 * t) + (8.0 if 0.4 <= t < 0.6 else 0.0)
    ay = 1.5 * math.cos(2.0 * math.pi * 1.1 * t) - 1.0
    az = 0.3 * math.sin(2.0 * math.pi * 0.5 * t) + (12.0 if 0.9 <= t < 1.0 else 0.0)
    return ax, ay, az


def as_vector(s: PlantState) -> np.ndarray:
    """(pos, vel, phi, theta, psi, p, q, r), the reference's state order."""
    return np.array([*s.pos, *s.vel, *s.att, *s.rates])


def test_coupled_maneuver_matches_the_math_md_reference_state_by_state(quadrotor_fmu):
    """All 12 states (and u1) after every tick equal the reference's to 1e-9.

    Same equations, same RK4, same sub-steps and held inputs: the two differ only by floating-point
    rounding (operation order, libm, the compiler's contractions), ~1e-16 relative per operation, carried by
    a stable closed loop over 1500 sub-steps; the measured gap is below 1e-15, so 1e-9 leaves six orders of
    margin, while flipping the sign of any gyroscopic, Euler-rate, f' or R e3 term in model.c moves
    some state by 0.1 or more.
    """
    ixx, iyy, izz = INERTIA
    with Plant(quadrotor_fmu) as plant:
        x = as_vector(plant.reset(parameters={"Ixx": ixx, "Iyy": iyy, "Izz": izz}, initial=START))
        assert list(x) == [*START.pos, *START.vel, 0.0, 0.0, START.yaw, 0.0, 0.0, 0.0]
        gap, tilt_clamped, thrust_clamped, tilt_max = 0.0, False, False, 0.0
        gyro = np.zeros(3)  # max |q r|, |p r|, |p q| (rad^2/s^2)
        for n in range(MANEUVER_STEPS):
            t = n * DT
            accel = maneuver_command(t)
            x = reference_step(x, accel, YAW_CMD)
            state = plant.step(t, DT, accel, YAW_CMD)
            thrust, phi_des, theta_des = reference_transformation(x, accel)
            gap = max(gap, np.max(np.abs(as_vector(state) - x)), abs(state.thrust - thrust) / THRUST_MAX)
            p, q, r = x[9:]
            gyro = np.maximum(gyro, np.abs([q * r, p * r, p * q]))
            tilt_clamped |= max(abs(phi_des), abs(theta_des)) == TILT_MAX
            thrust_clamped |= thrust == THRUST_MAX
            tilt_max = max(tilt_max, math.acos(math.cos(x[6]) * math.cos(x[7])))
    assert gap < 1e-9
    # the maneuver does what it is for: every gyroscopic product large, yaw turned, every limit reached
    assert np.all(gyro > 5.0)
    assert x[8] == pytest.approx(YAW_CMD, abs=math.radians(0.5))
    assert tilt_clamped and thrust_clamped
    assert tilt_max > TILT_MAX  # so u1's floor cos(phi) cos(theta) >= cos(tilt_max) engaged
