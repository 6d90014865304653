"""The quadrotor FMU's optional realism: rotors with first-order motors and speed limits, the command delay and
lag, and the wind. Each against the transfer function or closed form it should follow; the ideal parameters
against a trajectory recorded from the FMU before the realism existed."""

from __future__ import annotations

import hashlib
import math

import fmpy
import numpy as np
import pytest

from plant_fmu.plant import FmuCallError, InitialState, Plant
from tests.test_quadrotor_fmu import DT, START, YAW_CMD, maneuver_command

M, G = 4.0, 9.81  # kg, m/s^2
B = 1.3234e-5  # N/(rad/s)^2, Corke's thrust coefficient
HOVER = InitialState(pos=(1.0, 2.0, 3.0))

# Recorded from build/fmu/quadrotor.fmu at commit c76312a (before rotors, delay and wind were added): the
# coupled maneuver of test_quadrotor_fmu.py for 600 ticks, every output as float64 (pos, vel, att, rates,
# thrust), hashed; and three of its rows in hex.
RECORDED_SHA256 = "0ce06c26cae9bc47cd996b2e93980269bee8b285f627246f1c59a8dd8f85ad89"
RECORDED_ROWS = {
    99: ["0x1.6032e515091c4p+0", "0x1.d0ad46231f16fp+0", "0x1.8efd83e13e39ep+1", "0x1.6ec951b2d4379p+0",
         "-0x1.57fd3d4d224ccp-1", "0x1.2dd095d78ffd0p-2", "0x1.2858b6fabc6acp-1", "0x1.7f4fd3c3ad41bp-3",
         "0x1.08d368cba9e52p+0", "0x1.05966006fec3cp+0", "0x1.80c1ccd1346ccp-1", "0x1.e50fadaf19dffp-3",
         "0x1.89561b83b6160p+5"],
    599: ["0x1.a03098eb66d61p+2", "-0x1.5a5f0fcf6f1a2p+1", "0x1.73e4c7d83c178p+2", "0x1.2989c4a202295p+1",
          "-0x1.6a8e2448852b3p+1", "0x1.553a522fecdbbp+0", "0x1.706eb3cdb825fp-3", "-0x1.107ce9ae361e2p-8",
          "0x1.0c0427f4f8634p+0", "-0x1.2630a2973b3aap-6", "-0x1.2ca2b491763cep+0", "0x1.f7973e8b7cfe4p-8",
          "0x1.3f39a7afbd240p+5"],
}
IDEAL = {"rotor_dynamics": 0.0, "command_delay": 0.0, "command_lag": 0.0, "drag_coefficient": 0.0,
         "turb_sigma_x": 0.0, "turb_sigma_y": 0.0, "turb_sigma_z": 0.0}


def fly(fmu, parameters, accel, seconds, initial=HOVER, dt=DT):
    with Plant(fmu) as plant:
        plant.reset(parameters=parameters, initial=initial)
        return [plant.step(n * dt, dt, accel) for n in range(round(seconds / dt))]


@pytest.mark.parametrize("parameters", [{}, IDEAL, {**IDEAL, "wind_seed": 12345.0, "motor_tau": 0.3}],
                         ids=["defaults", "ideal-values", "unused-knobs"])
def test_ideal_parameters_reproduce_the_recorded_trajectory_bit_for_bit(quadrotor_fmu, parameters):
    with Plant(quadrotor_fmu) as plant:
        plant.reset(parameters=parameters, initial=START)
        rows = []
        for n in range(600):
            s = plant.step(n * DT, DT, maneuver_command(n * DT), YAW_CMD)
            rows.append([*s.pos, *s.vel, *s.att, *s.rates, s.thrust])
    table = np.array(rows, dtype="<f8")
    for i, row in RECORDED_ROWS.items():
        assert [float(v).hex() for v in table[i]] == row
    assert hashlib.sha256(table.tobytes()).hexdigest() == RECORDED_SHA256


@pytest.mark.parametrize("tau", [0.01, 0.025, 0.04])
def test_motor_time_constant_gives_the_first_order_thrust_step(quadrotor_fmu, tau):
    """Rotor speed w' = (w_c - w)/tau, thrust b w^2. For a step of the vertical command from hover (w0) to w_c,
    linearized: thrust - T0 = dT (1 - exp(-t/tau)), dT = b (w_c^2 - w0^2). Exactly, with d = w_c - w0 and
    E = exp(-t/tau), the thrust is that minus b d^2 E (1 - E), at most b d^2 / 4: the tolerance. For
    az = 0.2 m/s^2, d / w0 = 1 %, so the tolerance is 0.13 % of dT; a time constant 10 % off moves the thrust by
    3 % of dT at t = tau."""
    az = 0.2
    states = fly(quadrotor_fmu, {"rotor_dynamics": 1.0, "motor_tau": tau}, (0.0, 0.0, az), 5 * tau)
    w0, wc = math.sqrt(M * G / (4 * B)), math.sqrt(M * (G + az) / (4 * B))
    d_thrust, tolerance = 4 * B * (wc**2 - w0**2), 4 * B * (wc - w0) ** 2 / 4 + 1e-9
    for s in states:
        predicted = M * G + d_thrust * (1.0 - math.exp(-s.t / tau))
        assert abs(s.thrust - predicted) <= tolerance
    assert states[-1].thrust > M * G + 0.99 * d_thrust


@pytest.mark.parametrize("delay", [0.1, 0.2, 0.3])
def test_command_delay_shifts_the_step_response_by_the_delay(quadrotor_fmu, delay):
    """exp(-s D): the delayed response at t + D is the undelayed one at t. Both runs start in the same
    hover; the delayed one hovers for D first, and hover drifts by under 1e-6 m in 10 s
    (test_quadrotor_fmu.py), so 1e-9 over D <= 0.3 s bounds the gap with margin."""
    accel = (1.0, -0.5, 0.3)
    plain = fly(quadrotor_fmu, {}, accel, 1.0)
    delayed = fly(quadrotor_fmu, {"command_delay": delay}, accel, 1.0 + delay)
    shift = round(delay / DT)
    for s in delayed[:shift]:
        assert np.allclose(s.pos, HOVER.pos, atol=1e-9) and np.allclose(s.vel, 0.0, atol=1e-9)
    for a, b in zip(plain, delayed[shift:], strict=True):
        assert np.max(np.abs(np.subtract(a.pos, b.pos))) < 1e-9
        assert np.max(np.abs(np.subtract(a.att, b.att))) < 1e-9


@pytest.mark.parametrize("lag", [0.1, 0.3])
def test_command_lag_gives_the_first_order_vertical_response(quadrotor_fmu, lag):
    """1/(1 + tau s) on the acceleration command: along z the ideal plant is z'' = az exactly, so
    vz(t) = az (t - tau (1 - exp(-t/tau))). RK4 at 1 ms integrates this to ~1e-12; 1e-9 m/s is the tolerance."""
    az = 0.5
    for s in fly(quadrotor_fmu, {"command_lag": lag}, (0.0, 0.0, az), 1.0):
        assert s.vel[2] == pytest.approx(az * (s.t - lag * (1.0 - math.exp(-s.t / lag))), abs=1e-9)


def test_rotor_speed_limits_cap_the_thrust(quadrotor_fmu):
    """Corke's 1000 rad/s: at most 4 b 1000^2 = 52.9 N (thrust-to-weight 1.35), reached for a large climb;
    5 rad/s: at least 4 b 25 for a commanded fall."""
    up = fly(quadrotor_fmu, {"rotor_dynamics": 1.0, "motor_tau": 0.0}, (0.0, 0.0, 8.0), 0.2)
    assert max(s.thrust for s in up) == pytest.approx(4 * B * 1000.0**2, rel=1e-12)
    down = fly(quadrotor_fmu, {"rotor_dynamics": 1.0, "motor_tau": 0.0}, (0.0, 0.0, -G), 0.2)
    assert min(s.thrust for s in down) == pytest.approx(4 * B * 5.0**2, rel=1e-12)


def test_mean_wind_drags_the_vehicle_as_the_closed_form_says(quadrotor_fmu):
    """Hover command, mean wind w along x, drag F = c (w - v)^2: v' = (c/m)(w - v)^2, so
    w - v(t) = 1 / (1/w + c t / m). The attitude stays level, so x is exactly this."""
    w, c = 3.0, 0.061
    for s in fly(quadrotor_fmu, {"wind_x": w, "drag_coefficient": c}, (0.0, 0.0, 0.0), 20.0):
        assert s.vel[0] == pytest.approx(w - 1.0 / (1.0 / w + c * s.t / M), abs=1e-9)
        assert s.vel[1] == 0.0 and abs(s.vel[2]) < 1e-9


TURBULENT = {"drag_coefficient": 0.061, "wind_x": 3.0, "turb_sigma_x": 0.6, "turb_sigma_y": 0.6,
             "turb_sigma_z": 0.3}


def test_seeded_wind_is_deterministic(quadrotor_fmu):
    accel = (0.3, 0.0, 0.0)
    first = fly(quadrotor_fmu, {**TURBULENT, "wind_seed": 7.0}, accel, 5.0)
    again = fly(quadrotor_fmu, {**TURBULENT, "wind_seed": 7.0}, accel, 5.0)
    other = fly(quadrotor_fmu, {**TURBULENT, "wind_seed": 8.0}, accel, 5.0)
    assert first == again
    assert max(abs(a.vel[1] - b.vel[1]) for a, b in zip(first, other, strict=True)) > 1e-3


def test_turbulence_has_the_stated_intensity_and_correlation_time(quadrotor_fmu):
    """Each axis is a first-order Gauss-Markov process, std sigma, correlation time L/V. Over T = 400 s with
    L/V = 1 s the sample variance has a relative standard deviation sqrt(2 (L/V) / T) = 7 %, so the sample
    standard deviation is within 18 % (5 standard deviations) of sigma; the autocorrelation at L/V is
    exp(-1) = 0.37, within 0.15."""
    sigma, length, speed = (0.8, 0.5, 0.3), 3.0, 3.0
    start = {"turb_sigma_x": sigma[0], "turb_sigma_y": sigma[1], "turb_sigma_z": sigma[2], "wind_seed": 3.0,
             "turb_length_x": length, "turb_length_y": length, "turb_length_z": length, "turb_speed": speed}
    result = fmpy.simulate_fmu(str(quadrotor_fmu), start_values=start, stop_time=400.0, step_size=DT,
                               output_interval=0.05, output=["wind_vx", "wind_vy", "wind_vz"])
    lag = round(length / speed / 0.05)
    for name, s in zip(("wind_vx", "wind_vy", "wind_vz"), sigma, strict=True):
        w = result[name]
        assert abs(w.std() / s - 1.0) < 0.18
        assert np.corrcoef(w[:-lag], w[lag:])[0, 1] == pytest.approx(math.exp(-1.0), abs=0.15)


@pytest.mark.parametrize("name, value", [("rotor_dynamics", 0.5), ("motor_tau", -0.1), ("command_delay", 5.0),
                                         ("wind_seed", 1.5), ("turb_length_x", 0.0), ("wind_x", 80.0),
                                         ("rotor_speed_max", 2.0)])
def test_impossible_realism_parameters_are_refused_with_a_message(quadrotor_fmu, name, value):
    with Plant(quadrotor_fmu) as plant, pytest.raises(FmuCallError, match=name.split("_x")[0]):
        plant.reset(parameters={name: value})


def test_a_snapshot_holds_the_delay_line_and_the_turbulence(quadrotor_fmu):
    """fmi2GetFMUstate copies the model's memory too: rewinding replays the same delayed commands and wind."""
    with Plant(quadrotor_fmu) as plant:
        plant.reset(parameters={**TURBULENT, "wind_seed": 5.0, "command_delay": 0.05}, initial=HOVER)
        for n in range(20):
            plant.step(n * DT, DT, (0.5 * math.sin(n / 5), 0.2, 0.0))
        snapshot = plant.save()
        first = [plant.step((20 + n) * DT, DT, (0.0, -0.4, 0.1)) for n in range(40)]
        plant.restore(snapshot)
        again = [plant.step((20 + n) * DT, DT, (0.0, -0.4, 0.1)) for n in range(40)]
        plant.free_snapshot(snapshot)
    assert first == again
