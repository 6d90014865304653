"""Named parameter sets of this repo's quadrotor FMU (a scenario's ``[plant] config = "..."``).

``ideal`` is the FMU's own defaults written out: attitude loop and transformation T on a rigid body whose
thrust and torques act as requested, no delay, no wind. ``actuated`` adds four rotors: Corke's
``mdl_quadrotor`` thrust and torque coefficients and 5..1000 rad/s speed range, and a first-order motor
time constant of 0.025 s (the slower of the two in RotorS, Furrer et al., "RotorS: a modular Gazebo MAV
simulator framework", 2016, which PX4's Gazebo multicopters use: 0.0125 s spinning up, 0.025 s down).
``wind`` is the ideal plant in a moderate wind: a 3 m/s mean wind along +x, turbulence with the
MIL-F-8785C (MIL-HDBK-1797) low-altitude intensities for that wind (sigma_w = 0.1 W20, sigma_u = sigma_v =
sigma_w / (0.177 + 0.000823 h)^0.4 at the spec's 10 ft floor: 0.3 and 0.59 m/s) and scale lengths
(23 m and 3.05 m, the FMU's defaults), through the drag 0.5 rho Cd A with Cd A = 0.1 m^2 (our estimate for
a 0.63 m frame). The parameters of a scenario's ``[plant] parameters`` override those of its config.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

IDEAL: Mapping[str, float] = MappingProxyType({
    "rotor_dynamics": 0.0, "command_delay": 0.0, "command_lag": 0.0, "drag_coefficient": 0.0,
    "wind_x": 0.0, "wind_y": 0.0, "wind_z": 0.0, "turb_sigma_x": 0.0, "turb_sigma_y": 0.0, "turb_sigma_z": 0.0,
})
ACTUATED: Mapping[str, float] = MappingProxyType({
    **IDEAL, "rotor_dynamics": 1.0, "motor_tau": 0.025, "rotor_speed_min": 5.0, "rotor_speed_max": 1000.0,
})
MODERATE_WIND: Mapping[str, float] = MappingProxyType({
    "drag_coefficient": 0.5 * 1.225 * 0.1,  # kg/m, 0.5 rho Cd A
    "wind_x": 3.0, "wind_y": 0.0, "wind_z": 0.0,  # m/s
    "turb_sigma_x": 0.59, "turb_sigma_y": 0.59, "turb_sigma_z": 0.3,  # m/s
    "turb_length_x": 23.0, "turb_length_y": 23.0, "turb_length_z": 3.05,  # m
    "turb_speed": 3.0,  # m/s, the mean wind carries the turbulence past the vehicle
})
WIND: Mapping[str, float] = MappingProxyType({**IDEAL, **MODERATE_WIND})

CONFIGURATIONS: Mapping[str, Mapping[str, float]] = MappingProxyType(
    {"ideal": IDEAL, "actuated": ACTUATED, "wind": WIND})
