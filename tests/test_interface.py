"""The ASR interface and the PD baseline on an exact double integrator r'' = u_a (MATH.md)."""

import math

import numpy as np
import pytest

from planner_controller.control.interface import (
    DEFAULT_ALPHA,
    AccelerationLaw,
    AsrInterface,
    InterfaceError,
    PdController,
    check_input_bound,
    clamp_norm,
    disturbed_tracking_bound,
    input_bound,
    simulation_function,
    sufficient_bound,
    tracking_bound,
)
from planner_controller.control.kinematic import KinematicModel
from planner_controller.control.vector_field import DEFAULT_GAINS, Route
from planner_controller.grid import cell_center, cell_of

DT = 0.005  # s, the controller's tick

ROUTES = {
    "l-turn": [(3, 1, 2), (4, 1, 2), (5, 1, 2), (5, 2, 2), (5, 3, 2)],
    "reversal": [(3, 1, 2), (4, 1, 2), (5, 1, 2), (4, 1, 2), (3, 1, 2)],
    "3d-turns": [(3, 1, 2), (4, 1, 2), (4, 2, 2), (4, 2, 3), (3, 2, 3), (3, 3, 3), (3, 3, 2)],
}


def fly_double_integrator(route: Route, law: AccelerationLaw, duration: float) -> dict[str, np.ndarray]:
    """The controller's tick on r'' = u_a, with u_a held over each tick and integrated in closed form."""
    model = KinematicModel(route.v_max)
    z = cell_center(route.cells[0], route.h)
    r, r_dot = z.copy(), np.zeros(3)
    index = 0
    rows = {"e": [], "r_dot": [], "raw": [], "u": [], "v": []}
    for _ in range(int(round(duration / DT))):
        index = route.advance(z, index)
        v = route.field(z, index)
        raw = law.raw_command(v, z, r, r_dot)
        u = law.command(v, z, r, r_dot)
        for key, value in (("e", r - z), ("r_dot", r_dot), ("raw", raw), ("u", u), ("v", v)):
            rows[key].append(value)
        r, r_dot = r + r_dot * DT + 0.5 * u * DT**2, r_dot + u * DT
        z = model.step(z, v, DT)
    rows["e"].append(r - z)
    rows["r_dot"].append(r_dot)
    out = {key: np.array(value) for key, value in rows.items()}
    out["r_end"], out["z_end"] = r, z
    return out


def route_duration(route: Route, k: float) -> float:
    v_e = DEFAULT_GAINS.exit_ratio * route.v_max
    return (len(route) - 1) * route.h / v_e + 8.0 / k


@pytest.mark.parametrize("route_name", ROUTES)
@pytest.mark.parametrize("k", [1.0, 2.0])
@pytest.mark.parametrize("v_max", [0.3, 0.6, 0.9, 1.4])
def test_asr_tracking_error_stays_within_2_v_max_over_k(route_name, k, v_max):
    route = Route(ROUTES[route_name], v_max=v_max)
    law = AsrInterface(k=k)
    run = fly_double_integrator(route, law, route_duration(route, k))
    bound = tracking_bound(k, v_max)
    error = np.linalg.norm(run["e"], axis=1)
    assert error.max() <= bound
    # The simulation function bounds the error and stays below the bound from W(0) = 0.
    w = np.array([simulation_function(e, r_dot, law.alpha, k) for e, r_dot in zip(run["e"], run["r_dot"], strict=True)])
    assert np.all(error <= w + 1e-12)
    assert w.max() <= bound
    # The unclamped command never exceeds the tight input bound.
    assert np.linalg.norm(run["raw"], axis=1).max() <= input_bound(law.alpha, k, v_max)
    # The error is real (the vehicle lags Sigma_k by about v/k at speed) and the vehicle arrives.
    assert error.max() >= 0.4 * v_max / k
    assert cell_of(run["r_end"]) == route.cells[-1]
    assert np.linalg.norm(run["r_end"] - run["z_end"]) <= 0.02


def closed_loop_rk4(law: AsrInterface, v: np.ndarray, state: np.ndarray, dt: float) -> np.ndarray:
    """One RK4 step of (z, r, r_dot)' = (v, r_dot, u_a) with v constant: the interface in continuous time."""

    def derivative(x: np.ndarray) -> np.ndarray:
        z, r, r_dot = x[0:3], x[3:6], x[6:9]
        return np.concatenate([v, r_dot, law.raw_command(v, z, r, r_dot)])

    k1 = derivative(state)
    k2 = derivative(state + 0.5 * dt * k1)
    k3 = derivative(state + 0.5 * dt * k2)
    k4 = derivative(state + dt * k3)
    return state + (dt / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)


@pytest.mark.parametrize("alpha", [DEFAULT_ALPHA, 0.5, 1.0, 4.0])
@pytest.mark.parametrize("k", [1.0, 2.0])
@pytest.mark.parametrize("v_max", [0.3, 1.4])
def test_simulation_function_decays_above_the_bound_against_the_worst_velocity(alpha, k, v_max):
    # Theorem (Fainekos et al. 2009): W' <= -(k/2) W + v_max, so W - 2 v_max/k decays at least as
    # exp(-k t / 2) while it is positive. v is chosen each tick to push e the most: v = -v_max e/|e|.
    law = AsrInterface(alpha=alpha, k=k)
    bound = tracking_bound(k, v_max)
    rng = np.random.default_rng(int(100 * alpha + 10 * k + v_max))
    state = np.concatenate([np.zeros(3), rng.normal(size=3) * 4 * bound, rng.normal(size=3) * 2 * v_max])
    if simulation_function(state[3:6], state[6:9], alpha, k) <= 2 * bound:  # start well above the bound
        state[3:6] *= 4 * bound / np.linalg.norm(state[3:6])
    w0 = simulation_function(state[3:6], state[6:9], alpha, k)
    assert w0 > 2 * bound
    w_previous = w0
    n_steps = int(round(12.0 / k / DT))
    for n in range(1, n_steps + 1):
        e = state[3:6] - state[0:3]
        v = -v_max * e / np.linalg.norm(e)
        state = closed_loop_rk4(law, v, state, DT)
        w = simulation_function(state[3:6] - state[0:3], state[6:9], alpha, k)
        assert w <= max(w_previous, bound) * (1 + 1e-9)
        assert w - bound <= (w0 - bound) * math.exp(-k * n * DT / 2) * (1 + 1e-9)
        w_previous = w
    assert w_previous <= bound * 1.01


@pytest.mark.parametrize("alpha", [0.3, 1.0, 3.0])
@pytest.mark.parametrize("k", [0.5, 1.0, 2.0])
def test_derivative_of_w_squared_is_minus_k_w_squared_minus_2_e_dot_v(alpha, k):
    # d(W^2)/dt along z' = v, r'' = u_a, computed from the chain rule, against the identity of the proof.
    law = AsrInterface(alpha=alpha, k=k)
    rng = np.random.default_rng(3)
    for _ in range(50):
        v, z, r, r_dot = rng.normal(size=(4, 3))
        u = law.raw_command(v, z, r, r_dot)
        e, q = r - z, r - z + 2 * r_dot / k
        dw2 = 2 * e @ (r_dot - v) + 2 * alpha * q @ (r_dot - v + 2 * u / k)
        w2 = simulation_function(e, r_dot, alpha, k) ** 2
        assert dw2 == pytest.approx(-k * w2 - 2 * e @ v, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("alpha", [0.3, 1.0, 3.0])
@pytest.mark.parametrize("k", [1.0, 2.0])
def test_input_bound_holds_on_the_bounded_set_and_is_reached(alpha, k):
    law = AsrInterface(alpha=alpha, k=k, u_max=100.0)
    v_max = 0.9
    radius = tracking_bound(k, v_max)
    bound = input_bound(alpha, k, v_max)
    rng = np.random.default_rng(8)
    # Random states with W <= 2 v_max / k and |v| <= v_max: with q = e + 2 r_dot / k, (e, sqrt(alpha) q) is
    # in a ball of that radius.
    n = 20_000
    direction = rng.normal(size=(n, 6))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    scaled = direction * radius * rng.uniform(0, 1, size=(n, 1)) ** (1 / 6)
    e, q = scaled[:, :3], scaled[:, 3:] / math.sqrt(alpha)
    v = rng.normal(size=(n, 3))
    v *= v_max * rng.uniform(0, 1, size=(n, 1)) / np.linalg.norm(v, axis=1, keepdims=True)
    r_dot = k * (q - e) / 2
    z = rng.normal(size=(n, 3))
    assert np.linalg.norm(law.raw_command(v, z, z + e, r_dot), axis=1).max() <= bound
    # The maximiser of the Cauchy-Schwarz step: u_a = (k/2) v - (k^2/4) ((1 - alpha)/alpha e + 2 q).
    d = np.array([2.0, -1.0, 2.0]) / 3.0
    s = (1 + alpha) / alpha
    e_star, q_star = radius * (1 - alpha) / alpha / s * d, 2 * radius / (alpha * s) * d
    r_dot_star = k * (q_star - e_star) / 2
    assert simulation_function(e_star, r_dot_star, alpha, k) == pytest.approx(radius)
    u_star = law.raw_command(-v_max * d, np.zeros(3), e_star, r_dot_star)
    assert np.linalg.norm(u_star) == pytest.approx(bound, rel=1e-12)


@pytest.mark.parametrize("alpha", [0.1, 0.27, 0.5, 1.0, 2.0, 10.0])
def test_sufficient_bound_is_never_below_the_tight_bound_and_equal_at_alpha_1(alpha):
    assert sufficient_bound(alpha, 1.3, 0.7) >= input_bound(alpha, 1.3, 0.7) * (1 - 1e-12)
    assert (sufficient_bound(alpha, 1.3, 0.7) == pytest.approx(input_bound(alpha, 1.3, 0.7))) == (alpha == 1.0)


def test_bound_values():
    assert input_bound(1.0, 1.0, 1.4) == pytest.approx(2.1)
    assert input_bound(0.5, 2.0, 1.0) == pytest.approx(4.0)
    assert sufficient_bound(4.0, 1.0, 1.0) == pytest.approx(0.5 * (1 + 0.75 + 1.0))
    assert tracking_bound(2.0, 0.9) == pytest.approx(0.9)


@pytest.mark.parametrize("v_max", [0.3, 0.6, 0.9, 1.0, 1.08])
def test_default_alpha_satisfies_the_tight_input_bound_up_to_1_08_m_s(v_max):
    """alpha = 0.185: k v_max (1 + 1/(2 alpha)) = 3.70 v_max <= u_max = 4 m/s^2 up to 1.08 m/s."""
    report = AsrInterface().check(v_max)
    assert report.alpha == DEFAULT_ALPHA == 0.185 and report.k == 1.0 and report.u_max == 4.0
    assert report.tight_holds
    assert report.tracking_bound == pytest.approx(2 * v_max)


def test_default_alpha_needs_about_5_v_max_for_the_paper_s_condition_at_the_thesis_speed():
    assert not AsrInterface().check(1.1).tight_holds
    assert sufficient_bound(DEFAULT_ALPHA, 1.0, 1.4) == pytest.approx(7.04, abs=0.01)
    assert check_input_bound(DEFAULT_ALPHA, 1.0, 1.4, 7.1).sufficient_holds


def test_alpha_below_0_27_breaks_the_bound_at_the_thesis_speed():
    assert check_input_bound(0.27, 1.0, 1.4, 4.0).tight_holds
    assert not check_input_bound(0.26, 1.0, 1.4, 4.0).tight_holds


def test_bound_report_for_a_violated_bound():
    report = check_input_bound(1.0, 2.0, 1.4, 4.0)
    assert report.tight_bound == pytest.approx(4.2)
    assert not report.tight_holds and not report.sufficient_holds
    assert "EXCEEDS" in report.summary() and "\n" not in report.summary()
    values = report.as_dict()
    assert values["tight_holds"] is False and values["tracking_bound"] == pytest.approx(1.4)


def test_asr_is_the_thesis_formula_at_k_1():
    law = AsrInterface(alpha=0.5)
    v, z, r, r_dot = np.array([0.4, 0, 0]), np.array([1.0, 2, 3]), np.array([1.2, 1.9, 3]), np.array([0.1, 0, -0.2])
    expected = v / 2 - ((1 + 0.5) / (4 * 0.5)) * (r - z) - r_dot
    np.testing.assert_allclose(law.command(v, z, r, r_dot), expected)
    assert expected[0] < 0.2  # the vehicle ahead of z in x is held back


def test_pd_gains_are_table_1():
    pd = PdController()
    assert (pd.kp_xy, pd.kd_xy, pd.kp_z, pd.kd_z, pd.u_max) == (1.061, 0.911, 0.966, 1.061, 4.0)


def test_pd_command_pulls_r_toward_z_and_r_dot_toward_v():
    pd = PdController()
    z, r = np.array([1.0, -2.0, 0.5]), np.zeros(3)
    v, r_dot = np.array([0.0, 0.0, 0.3]), np.array([0.2, 0.0, 0.0])
    u = pd.command(v, z, r, r_dot)
    np.testing.assert_allclose(u, [1.061 * 1.0 - 0.911 * 0.2, 1.061 * -2.0, 0.966 * 0.5 + 1.061 * 0.3])
    # On r'' = u_a with z fixed, the error dies out (it would grow if a sign were flipped).
    r, r_dot = np.zeros(3), np.zeros(3)
    for _ in range(int(20 / DT)):
        u = pd.command(np.zeros(3), z, r, r_dot)
        r, r_dot = r + r_dot * DT + 0.5 * u * DT**2, r_dot + u * DT
    np.testing.assert_allclose(r, z, atol=0.01)


@pytest.mark.parametrize("law", [AsrInterface(), PdController()], ids=["asr", "pd"])
def test_clamp_keeps_the_direction_and_limits_the_norm(law):
    v, z, r, r_dot = np.zeros(3), np.array([30.0, -10.0, 5.0]), np.zeros(3), np.array([0.0, 1.0, 0.0])
    raw = law.raw_command(v, z, r, r_dot)
    assert np.linalg.norm(raw) > law.u_max
    u = law.command(v, z, r, r_dot)
    assert np.linalg.norm(u) == pytest.approx(law.u_max)
    np.testing.assert_allclose(u / np.linalg.norm(u), raw / np.linalg.norm(raw))
    small = (np.zeros(3), np.array([0.1, 0.0, 0.0]), np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(law.command(*small), law.raw_command(*small))


def test_clamp_norm():
    np.testing.assert_allclose(clamp_norm([3.0, 0.0, 4.0], 2.5), [1.5, 0.0, 2.0])
    np.testing.assert_array_equal(clamp_norm([0.3, 0.0, 0.4], 2.5), [0.3, 0.0, 0.4])


@pytest.mark.parametrize(
    "make",
    [
        lambda: AsrInterface(alpha=0.0),
        lambda: AsrInterface(k=-1.0),
        lambda: AsrInterface(u_max=math.nan),
        lambda: PdController(kp_xy=-1.0),
        lambda: PdController(u_max=0.0),
        lambda: check_input_bound(1.0, 1.0, 0.0, 4.0),
        lambda: input_bound(-1.0, 1.0, 1.0),
    ],
)
def test_invalid_parameters_are_rejected(make):
    with pytest.raises(InterfaceError):
        make()


def test_both_laws_are_acceleration_laws_with_their_names():
    assert isinstance(AsrInterface(), AccelerationLaw) and AsrInterface.name == "asr"
    assert isinstance(PdController(), AccelerationLaw) and PdController.name == "pd"


def fly_disturbed(alpha: float, k: float, v_max: float, disturbance, seconds: float = 40.0, seed: int = 0):
    """r'' = u_a + d on an exact double integrator (no clamp), z' = v with |v| = v_max in a direction that
    changes every 2 s at random; d = disturbance(e, r_dot). Returns the largest |e| and the last (m)."""
    rng = np.random.default_rng(seed)
    law = AsrInterface(alpha=alpha, k=k, u_max=1e9)
    z, r, r_dot, h, worst = np.zeros(3), np.zeros(3), np.zeros(3), 1e-3, 0.0
    v = np.zeros(3)
    for n in range(int(seconds / h)):
        if n % 2000 == 0:
            direction = rng.normal(size=3)
            v = v_max * direction / np.linalg.norm(direction)
        u = law.raw_command(v, z, r, r_dot) + disturbance(r - z, r_dot)
        r, r_dot, z = r + h * r_dot + 0.5 * h * h * u, r_dot + h * u, z + h * v
        worst = max(worst, float(np.linalg.norm(r - z)))
    return worst, float(np.linalg.norm(r - z))


@pytest.mark.parametrize("alpha, k, d_max", [(1.0, 1.0, 0.3), (0.185, 1.0, 0.3), (4.0, 2.0, 1.0), (0.5, 3.0, 2.0)])
def test_disturbed_tracking_bound_holds_against_the_worst_disturbance(alpha, k, d_max):
    """d = d_max along e + 2 r_dot / k, the direction that makes W grow fastest (the bound's derivation)."""
    def worst(e, r_dot):
        q = e + 2.0 * r_dot / k
        norm = np.linalg.norm(q)
        return d_max * q / norm if norm > 0 else np.zeros(3)

    bound = disturbed_tracking_bound(alpha, k, 0.8, d_max)
    assert fly_disturbed(alpha, k, 0.8, worst)[0] <= bound
    assert bound == pytest.approx(2 * 0.8 / k + 4 * math.sqrt(alpha) * d_max / k**2)


@pytest.mark.parametrize("alpha", [0.185, 1.0, 4.0])
def test_a_constant_disturbance_uses_a_fixed_share_of_the_disturbance_term(alpha):
    """With v = 0 a constant d gives the steady error d / (k^2 (1 + alpha) / (4 alpha)): sqrt(alpha)/(1 + alpha)
    of the term 4 sqrt(alpha) d / k^2, so the term is not vacuous (half of it at alpha = 1)."""
    k, d = 1.0, np.array([0.0, 0.4, 0.0])
    worst, steady = fly_disturbed(alpha, k, 1e-12, lambda e, r_dot: d, seconds=60.0)
    term = disturbed_tracking_bound(alpha, k, 1e-12, 0.4)
    assert steady == pytest.approx(term * math.sqrt(alpha) / (1 + alpha), rel=1e-3)
    assert worst <= term


def test_disturbed_bound_rejects_a_negative_disturbance():
    with pytest.raises(InterfaceError, match="d_max"):
        disturbed_tracking_bound(1.0, 1.0, 1.0, -0.1)
