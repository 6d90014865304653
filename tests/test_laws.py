"""Acceleration laws as plugins: a third law, a feed-forward PD, registered from this module only, loads from
a scenario, flies the comparison route in process, writes its metrics and is tuned, with no other module
changed; the registry's checks and the one-line error that lists the registered kinds."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
from numpy.typing import ArrayLike

from planner_controller.control import laws
from planner_controller.control.interface import AsrInterface, PdController, clamp_norm
from planner_controller.control.laws import PD_KD, PD_KP, Law, LawError, PdLaw, Range, SearchSpace
from planner_controller.exits import ExitStatus
from planner_controller.flight import runtime
from planner_controller.scenario import ScenarioError, load
from planner_controller.studies import tune, tune_report
from tests.flights import trace_sha256

REPO = Path(__file__).resolve().parent.parent
COMPARISON = REPO / "scenarios" / "routes" / "comparison.toml"
KFF = (0.0, 1.5)  # the feed-forward weight's tuning box


@dataclass(frozen=True)
class FeedForwardPd(PdLaw):
    """PD plus the reference's acceleration: u_a = kp (z - r) + kd (v - r_dot) + kff dv/dt, with dv/dt the
    backward difference of the kinematic model's velocity over one tick (0 on the first tick)."""

    name: ClassVar[str] = "ffpd"
    ranges: ClassVar[Mapping[str, Range]] = {**PdLaw.ranges, "kff": Range("a weight", 0.0, 10.0)}
    kff: float = 1.0  # dimensionless, weight of the feed-forward term
    dt: float | None = field(default=None, init=False, compare=False)  # s, the control tick (from build)
    last_v: list = field(default_factory=list, init=False, repr=False, compare=False)  # m/s, the last tick's v

    @classmethod
    def build(cls, params: Mapping[str, float], dt: float | None = None) -> Law:
        law = super().build(params, dt)
        object.__setattr__(law, "dt", dt)
        return law

    @classmethod
    def search_space(cls, objective: str, u_max: float, bound_speed: float) -> SearchSpace:
        return SearchSpace(names=("kp_xy", "kd_xy", "kp_z", "kd_z", "kff"), bounds=(PD_KP, PD_KD, PD_KP, PD_KD, KFF))

    def raw_command(self, v: ArrayLike, z: ArrayLike, r: ArrayLike, r_dot: ArrayLike) -> np.ndarray:
        v = np.array(v, dtype=float)
        a_ref = (v - self.last_v[0]) / self.dt if self.last_v else np.zeros(3)
        self.last_v[:] = [v]
        return super().raw_command(v, z, r, r_dot) + self.kff * a_ref


@pytest.fixture
def ffpd(monkeypatch):
    """The registry with the feed-forward PD in it, for one test (the other test modules never see it)."""
    monkeypatch.setattr(laws, "_LAWS", dict(laws._LAWS))
    return laws.register(FeedForwardPd)


def comparison(tmp_path: Path, controller: str) -> Path:
    """The comparison route with its [controller] table replaced."""
    path = tmp_path / "comparison.toml"
    path.write_text(COMPARISON.read_text().replace('kind = "asr"', controller))
    return path


def test_the_third_law_loads_from_a_scenario_with_its_own_key(ffpd, tmp_path):
    spec = load(comparison(tmp_path, 'kind = "ffpd"\nkff = 0.5\nkp_xy = 2.0')).controller
    law = spec.law(dt=0.005)
    assert type(law) is FeedForwardPd
    assert (law.kff, law.kp_xy, law.kd_z, law.dt) == (0.5, 2.0, laws.PD_TABLE_1["kd_z"], 0.005)
    assert spec.changed("pd").law() == PdLaw(kp_xy=2.0)  # the same table flies the PD without kff
    with pytest.raises(ScenarioError, match=r"controller\.kff: expected a weight in \[0, 10\], found number 11"):
        load(comparison(tmp_path, 'kind = "ffpd"\nkff = 11'))


def test_the_feed_forward_term_is_the_reference_acceleration(ffpd):
    dt, kff = 0.01, 0.7
    law = laws.law_class("ffpd").build({"kff": kff, "u_max": 100.0}, dt)
    pd = PdLaw(u_max=100.0)
    z, r, r_dot = np.array([1.0, 2.0, 3.0]), np.array([1.1, 1.9, 3.2]), np.array([0.1, 0.0, -0.2])
    v0, v1 = np.array([0.3, 0.0, 0.1]), np.array([0.2, 0.1, 0.1])
    np.testing.assert_allclose(law.command(v0, z, r, r_dot), pd.command(v0, z, r, r_dot))  # no history yet
    expected = pd.raw_command(v1, z, r, r_dot) + kff * (v1 - v0) / dt  # written out: (-7, 7, 0) from the term
    np.testing.assert_allclose(law.command(v1, z, r, r_dot), expected)
    np.testing.assert_allclose(expected - pd.raw_command(v1, z, r, r_dot), [-7.0, 7.0, 0.0])
    law.command(v0, z, r, r_dot)
    far = law.command(v1 * 100.0, z, r, r_dot)  # a large jump is clamped like every law's command
    assert np.linalg.norm(far) == pytest.approx(100.0)
    np.testing.assert_allclose(far, clamp_norm(far, 100.0))


def test_the_third_law_flies_the_comparison_route_in_process(ffpd, tmp_path, quadrotor_fmu):
    """With kff = 0 it is the PD, tick for tick; with the feed-forward it flies the route to its goal, and its
    metrics say which law flew with which parameters, and that it has no tracking bound."""
    traces = {}
    for name, table in (("pd", 'kind = "pd"'), ("ffpd0", 'kind = "ffpd"\nkff = 0.0'),
                        ("ffpd", 'kind = "ffpd"\nkff = 1.0')):
        scenario = load(comparison(tmp_path, table))
        result = runtime.run_route(scenario, tmp_path / name, fmu=quadrotor_fmu, figures=False, link="inproc")
        assert result.status is ExitStatus.GOAL, (name, result.fault)
        metrics = json.loads((result.folder / "metrics.json").read_text())
        traces[name] = trace_sha256(result.folder)  # the numbers (the files differ in the law they name)
        assert metrics["controller"] == scenario.controller.kind
        assert metrics["bound_m"] is None and metrics["bound_violated"] is None
        assert metrics["interface"] == scenario.controller.law().values()
    assert traces["ffpd0"] == traces["pd"]
    assert traces["ffpd"] != traces["pd"]
    assert json.loads((next((tmp_path / "ffpd").glob("*/metrics.json"))).read_text())["interface"]["kff"] == 1.0


def test_the_third_law_is_tuned_and_its_gains_file_flies_it(ffpd, tmp_path, quadrotor_fmu):
    problem = tune.problem_for("ffpd", "ramp", fmu=quadrotor_fmu, ramp=tune.Ramp(duration=1.0))
    assert problem.names == ("kp_xy", "kd_xy", "kp_z", "kd_z", "kff")
    assert dict(problem.start_gains) == {**laws.PD_TABLE_1, "kff": 1.0}
    try:
        result = tune.tune(problem, tune.TuneOptions(seed=2, max_evals=10, workers=1))
    finally:
        tune.close_plants()
    assert result.best.cost <= result.start.cost and result.bound is None
    lo, hi = np.array(problem.bounds).T
    assert np.all(lo <= result.x) and np.all(np.array(result.x) <= hi)
    gains = tmp_path / "gains.toml"
    gains.write_text(tune_report.gains_toml(result, "test"))
    spec = load(comparison(tmp_path, f'gains = "{gains}"')).controller
    assert spec.kind == "ffpd"
    assert spec.law() == FeedForwardPd(**result.gains, u_max=problem.u_max)


def test_an_unknown_kind_is_one_line_listing_the_registered_kinds(ffpd, tmp_path):
    with pytest.raises(ScenarioError) as caught:
        load(comparison(tmp_path, 'kind = "lqr"'))
    assert str(caught.value).endswith("controller.kind: expected one of 'asr', 'pd', 'ffpd', found string 'lqr'")
    with pytest.raises(LawError, match="must be one of asr, pd, ffpd, got 'lqr'"):
        laws.law_class("lqr")
    with pytest.raises(tune.TuneError, match="--controller: expected one of asr, pd, ffpd, found 'lqr'"):
        tune.problem_for("lqr", "ramp")


def test_the_command_line_refuses_an_unknown_kind_with_one_line_and_exit_2(tmp_path):
    path = comparison(tmp_path, 'kind = "lqr"')
    proc = subprocess.run([sys.executable, "-m", "planner_controller", "run", str(path), "--out", str(tmp_path)],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 2
    (line,) = proc.stderr.strip().splitlines()
    assert line.endswith("controller.kind: expected one of 'asr', 'pd', found string 'lqr'")


@pytest.mark.parametrize(("change", "message"), [
    ({"name": "asr"}, "name 'asr' is taken by AsrLaw"),
    ({"name": "two words"}, "name: expected an identifier"),
    ({"ranges": {**PdLaw.ranges}}, "ranges: expected one per parameter"),
    ({"ranges": {**PdLaw.ranges, "kff": Range("a weight", 0.0, 10.0),
                 "u_max": Range("an acceleration", 0.5, 10.0, "m/s^2")}}, "u_max: expected the default 4.0 and range"),
])
def test_the_registry_refuses_a_law_that_would_clash(monkeypatch, change, message):
    monkeypatch.setattr(laws, "_LAWS", dict(laws._LAWS))
    clash = type("Clash", (FeedForwardPd,), change)
    with pytest.raises(LawError, match=message):
        laws.register(clash)
    assert laws.kinds() == ("asr", "pd")


def test_the_registry_refuses_a_parameter_without_a_number_for_default(monkeypatch):
    monkeypatch.setattr(laws, "_LAWS", dict(laws._LAWS))

    @dataclass(frozen=True)
    class Listed(FeedForwardPd):
        name: ClassVar[str] = "listed"
        kff: tuple = (1.0,)  # dimensionless

    with pytest.raises(LawError, match=r"Listed: kff: expected a number as its default, found \(1.0,\)"):
        laws.register(Listed)
    assert "listed" not in laws.kinds()


# ---- the laws of the thesis load as they did --------------------------------------------------------------

THESIS_DEFAULTS = {"u_max": 4.0, "alpha": 0.185, "k": 1.0,  # MATH.md, and the alpha the steady error implies
                   "kp_xy": 1.061, "kd_xy": 0.911, "kp_z": 0.966, "kd_z": 1.061}  # thesis Table 1
SHIPPED = sorted([*(REPO / "scenarios").rglob("*.toml"), *(REPO / "tests" / "missions").glob("*.toml")])


def thesis_law(table: Mapping[str, float], kind: str):
    """The law a [controller] table gave before the registry: the interface or the PD, from its numbers."""
    values = {**THESIS_DEFAULTS, **table}
    if kind == "asr":
        return AsrInterface(alpha=values["alpha"], k=values["k"], u_max=values["u_max"])
    return PdController(**{key: values[key] for key in ("kp_xy", "kd_xy", "kp_z", "kd_z", "u_max")})


def assert_same_law(law, expected) -> None:
    """Same class of math, same parameters, and the same command on seeded random inputs, bit for bit."""
    assert isinstance(law, type(expected)) and law.values() == {k: getattr(expected, k) for k in law.values()}
    rng = np.random.default_rng(17)
    for v, z, r, r_dot in rng.normal(size=(50, 4, 3)) * 2.0:
        assert np.array_equal(law.command(v, z, r, r_dot), expected.command(v, z, r, r_dot))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_scenario_flies_the_law_it_flew_before(path):
    table = tomllib.loads(path.read_text()).get("controller", {})
    spec = load(path).controller
    assert spec.kind == table.get("kind", "asr")
    assert spec.params == {**THESIS_DEFAULTS, **{k: v for k, v in table.items() if k != "kind"}}
    for kind in ("asr", "pd"):  # and a study that switches the kind gets the other law with the same table
        assert_same_law(spec.changed(kind).law(), thesis_law(spec.params, kind))


@pytest.mark.parametrize("kind", ["asr", "pd"])
def test_the_committed_tuning_outputs_load_as_the_gains_they_were(tmp_path, kind):
    """docs/results' tuned gains, written as `tune` writes a gains file, load into the same numbers and law."""
    tuned = json.loads((REPO / "docs" / "results" / "results.json").read_text())["E6"]["tuning"][kind]["controller"]
    keys = ("alpha", "k") if kind == "asr" else ("kp_xy", "kd_xy", "kp_z", "kd_z")
    gains = tmp_path / "gains.toml"
    gains.write_text("[controller]\n" + f'kind = "{kind}"\nu_max = {tuned["u_max"]!r}\n'
                     + "".join(f"{key} = {tuned[key]!r}\n" for key in keys))
    spec = load(comparison(tmp_path, f'gains = "{gains}"')).controller
    assert (spec.kind, spec.params) == (kind, tuned)
    assert_same_law(spec.law(), thesis_law(tuned, kind))

