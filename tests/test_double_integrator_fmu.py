"""The double-integrator FMU is r'' = u_a exactly."""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmu.plant import InitialState, Plant

DT = 0.005


@pytest.mark.parametrize(
    ("r0", "v0", "a"),
    [((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, -0.5, 0.3)),
     ((3.5, 1.5, 2.5), (0.4, -0.2, 0.1), (-0.7, 0.9, -1.1))],
)
def test_constant_input_matches_the_closed_form(double_integrator_fmu, r0, v0, a):
    r0, v0, a = map(np.array, (r0, v0, a))
    with Plant(double_integrator_fmu) as plant:
        plant.reset(initial=InitialState(pos=tuple(r0), vel=tuple(v0)))
        for n in range(2000):  # 10 s
            state = plant.step(n * DT, DT, a)
            t = (n + 1) * DT
            assert np.max(np.abs(np.array(state.pos) - (r0 + v0 * t + a * t**2 / 2))) < 1e-9
            assert np.max(np.abs(np.array(state.vel) - (v0 + a * t))) < 1e-9


def test_optional_outputs_read_zero(double_integrator_fmu):
    with Plant(double_integrator_fmu) as plant:
        state = plant.reset()
        state = plant.step(0.0, DT, (1.0, 1.0, 1.0), yaw=0.5)
    assert state.att == (0.0, 0.0, 0.0)
    assert state.thrust == 0.0
    assert "yaw_cmd" not in plant.binding.variables
