"""The kinematic model Sigma_k: z' = v, |v| <= v_max (MATH.md, "Abstract kinematic model")."""

import math

import numpy as np
import pytest

from planner_controller.control.kinematic import KinematicError, KinematicModel, SpeedLimitError, fly, step
from planner_controller.control.vector_field import Route
from planner_controller.grid import cell_center


def test_step_is_the_exact_solution_for_a_constant_velocity():
    z0, v, dt = np.array([3.5, 1.5, 2.5]), np.array([0.3, -0.4, 0.1]), 0.005
    np.testing.assert_array_equal(step(z0, v, dt), z0 + v * dt)
    # Ten steps of dt are one step of 10 dt (exact, up to rounding), which Euler on z' = v guarantees.
    z = z0
    for _ in range(10):
        z = step(z, v, dt)
    np.testing.assert_allclose(z, step(z0, v, 10 * dt), atol=1e-14)


@pytest.mark.parametrize("dt", [0.0, -0.005, math.nan, math.inf])
def test_step_rejects_a_bad_dt(dt):
    with pytest.raises(KinematicError):
        step(np.zeros(3), np.zeros(3), dt)


def test_model_accepts_v_max_and_rejects_faster_velocities():
    model = KinematicModel(v_max=0.6)
    direction = np.array([1.0, 2.0, -2.0]) / 3.0
    np.testing.assert_allclose(model.step(np.zeros(3), 0.6 * direction, 0.01), 0.006 * direction)
    with pytest.raises(SpeedLimitError, match="exceeds v_max"):
        model.step(np.zeros(3), 0.601 * direction, 0.01)
    with pytest.raises(SpeedLimitError):
        model.step(np.zeros(3), np.array([math.nan, 0.0, 0.0]), 0.01)


@pytest.mark.parametrize("v_max", [0.0, -1.0, math.nan])
def test_model_rejects_a_bad_v_max(v_max):
    with pytest.raises(KinematicError):
        KinematicModel(v_max=v_max)


def test_fly_records_the_path_the_controller_would_fly():
    route = Route([(3, 1, 2), (4, 1, 2), (4, 2, 2)], v_max=0.9)
    dt, n_steps = 0.005, 900
    path = fly(route, cell_center((3, 1, 2)), dt, n_steps)
    assert path.z.shape == (n_steps + 1, 3) and path.v.shape == (n_steps, 3)
    np.testing.assert_array_equal(path.t, np.arange(n_steps + 1) * dt)
    np.testing.assert_allclose(np.diff(path.z, axis=0), path.v * dt, atol=1e-15)
    for n in (0, 400, n_steps - 1):
        np.testing.assert_array_equal(path.v[n], route.field(path.z[n], int(path.index[n])))
    # From the centre of (3, 1, 2) at v_e = 0.72 m/s the exit facet x = 4 is 0.5 m away.
    first_exit = int(np.argmax(path.index >= 1))
    assert first_exit * dt == pytest.approx(0.5 / 0.72, abs=dt)
