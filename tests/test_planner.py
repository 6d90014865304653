"""The mission planner flown on the mission scenarios, with a stand-in for the plant; and the planner thread.

The stand-in is the controller's own loop without the FMU: a RouteFollower (vector fields, Sigma_k and the
scenario's acceleration law) at dt = 5 ms, the planner updated every 20th tick as the runtime does, and a
vehicle that either tracks z perfectly or is the double integrator r'' = u_a, integrated exactly over each
tick. Deterministic and fast: no FMU, no sockets, no sleeps.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, replace
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

from planner_controller.control.controller import RouteFollower, route_of
from planner_controller.control.interface import AsrInterface
from planner_controller.flight.planner_thread import PlannerThread
from planner_controller.grid import cell_center, cell_of, coarse_of, manhattan
from planner_controller.plan import PlanUpdate
from planner_controller.planning.environment import Box, Environment, LocalRequest
from planner_controller.planning.ltl import EmptyLanguageError, FormulaSyntaxError, UnknownPropositionError
from planner_controller.planning.modes import PlannerMode
from planner_controller.planning.planner import MissionPlanner, MissionSpec, MissionSpecError, verify_visits
from planner_controller.planning.product import PlanningError
from planner_controller.scenario import Scenario, load

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
DT = 0.005  # s, the control tick
PLANNER_EVERY = 20  # ticks: the planner's period of 0.1 s
F8 = "GF photo & G(photo -> X upload) & G(upload -> X photo)"


@dataclass
class Flight:
    """What a flown mission left behind."""

    planner: MissionPlanner
    events: list[dict] = field(default_factory=list)
    updates: list[tuple[float, np.ndarray, PlanUpdate]] = field(default_factory=list)  # (t, z, update)
    calls: list[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=list)  # (t, z, r) of update()
    fine_speed: float = 0.0  # m/s, the largest |v| while z was in a fine region
    in_fine_obstacle: bool = False  # z ever inside a fine obstacle
    t_end: float = 0.0  # s

    def of(self, name: str) -> list[dict]:
        return [e for e in self.events if e["event"] == name]

    @property
    def verification(self) -> dict:
        return self.planner.verification()


def _in_fine_obstacle(env: Environment, z: np.ndarray) -> bool:
    region = env.fine_region(cell_of(z, env.cell_size))
    if region is None:
        return False
    fine = cell_of(z, env.cell_size / region.refinement)
    local = tuple(f - c * region.refinement for f, c in zip(fine, region.cell, strict=True))
    return local in region.obstacles


def fly(env: Environment, mission: MissionSpec, start, v_max: float, v_slow: float, t_max: float,
        vehicle: str = "perfect", law=None) -> Flight:
    """Fly a mission until it finishes or t_max (s) of simulated time passes."""
    planner = MissionPlanner(env, mission, start, v_max, v_slow)
    flight = Flight(planner)
    update = planner.start(0.0)
    z0 = cell_center(start, env.cell_size)
    flight.updates.append((0.0, z0.copy(), update))
    follower = RouteFollower(route_of(update), law or AsrInterface(), DT, z0=z0)
    r, r_dot = z0.copy(), np.zeros(3)
    flight.events += planner.events()
    for k in range(round(t_max / DT)):
        t = k * DT
        if k and k % PLANNER_EVERY == 0:
            flight.calls.append((t, follower.z.copy(), r.copy()))
            update = planner.update(t, follower.z, r)
            if update is not None:
                flight.updates.append((t, follower.z.copy(), update))
                follower.set_route(route_of(update))
            flight.events += planner.events()
            if planner.finished:
                break
        tick = follower.tick(t, r, r_dot)
        if env.fine_region(cell_of(tick.z, env.cell_size)) is not None:
            flight.fine_speed = max(flight.fine_speed, float(np.linalg.norm(tick.v)))
        flight.in_fine_obstacle |= _in_fine_obstacle(env, tick.z)
        if vehicle == "perfect":
            r = follower.z.copy()
        else:  # the double integrator r'' = u_a, exact for u_a held over the tick
            u_a = np.array(tick.u_a)
            r, r_dot = r + r_dot * DT + 0.5 * u_a * DT**2, r_dot + u_a * DT
    flight.t_end = t
    return flight


def fly_scenario(scenario: Scenario, vehicle: str = "perfect", **changes) -> Flight:
    mission = replace(scenario.mission, **changes)
    v = scenario.vehicle
    return fly(scenario.environment, mission, v.start, v.v_max, v.v_slow, scenario.run.duration, vehicle,
               scenario.controller.law())


_FLIGHTS: dict[tuple, Flight] = {}


def flown(name: str, vehicle: str = "perfect", **changes) -> Flight:
    """A shipped mission scenario flown once per test session (the flights are deterministic)."""
    key = (name, vehicle, tuple(sorted(changes.items())))
    if key not in _FLIGHTS:
        _FLIGHTS[key] = fly_scenario(load(SCENARIOS / f"{name}.toml"), vehicle, **changes)
    return _FLIGHTS[key]


MISSIONS = ["surveillance", "narrow_passage", "fine_area", "trap"]


# ---- the surveillance mission (thesis sections 4 and 6.3) ------------------------------------------------


def test_surveillance_flies_two_cycles_serving_the_urgent_request_first():
    flight = flown("surveillance", vehicle="double_integrator")
    result = flight.verification
    assert flight.planner.finished and result["cycles"] == 2
    assert result["visits"] == [["photo"], ["upload"], ["photo"], ["upload"], ["photo"]]
    assert result["mission_consistent"] is True and result["plan_verified"] is True
    assert result["mission_satisfied"] is None  # GF photo is never decided by a finite run
    served = result["local_requests_served"]
    assert [s["name"] for s in served] == ["extinguish", "assist"]
    assert result["local_requests_in_priority_order"] is True
    first_upload = next(e["t"] for e in flight.of("visit") if e["labels"] == ["upload"])
    assert all(s["t"] < first_upload for s in served)  # both on the first photo -> upload leg
    # Not trivially in order: the vehicle was heading for assist when extinguish appeared, and turned.
    targets = [(e["t"], tuple(e["target"])) for e in flight.of("replan") if e["kind"] == "local_request"]
    first = {cell: next(t for t, c in targets if c == cell) for cell in ((5, 10, 1), (7, 8, 1))}
    assert first[(5, 10, 1)] < 15.0 <= first[(7, 8, 1)] < served[0]["t"]
    assert [e["event"] for e in flight.of("cycle")] == ["cycle", "cycle"]


def test_a_request_counts_only_once_the_vehicle_is_in_its_cell():
    flight = flown("surveillance", vehicle="double_integrator")
    env = flight.planner.env
    arrivals = [e for e in flight.events if e["event"] in ("visit", "served") and not e.get("start")]
    assert len(arrivals) == 6
    at = {t: i for i, (t, _, _) in enumerate(flight.calls)}
    waited = 0
    for e in arrivals:
        i = at[e["t"]]
        _, z, r = flight.calls[i]
        assert cell_of(z, env.cell_size) == cell_of(r, env.cell_size) == tuple(e["cell"])
        _, z_before, _ = flight.calls[i - 1]
        waited += cell_of(z_before, env.cell_size) == tuple(e["cell"])  # z was there first
    assert waited >= 4  # the double integrator lags: z hovered in the cell until r arrived


@pytest.mark.parametrize(("assist", "extinguish", "order"), [
    (1, 0, ["extinguish", "assist"]),  # the thesis's priorities
    (0, 1, ["assist", "extinguish"]),  # swapped: the order follows the priorities, not the geometry
])
def test_local_requests_are_served_by_priority(assist, extinguish, order):
    scenario = load(SCENARIOS / "surveillance.toml")
    env = scenario.environment
    prio = {"assist": assist, "extinguish": extinguish}
    local = tuple(replace(r, priority=prio[r.name]) for r in env.local_requests)
    changed = replace(scenario, environment=replace(env, local_requests=local))
    result = fly_scenario(changed).verification
    assert [s["name"] for s in result["local_requests_served"]] == order
    assert result["local_requests_in_priority_order"] is True


def test_priority_order_verification_fails_when_the_urgent_request_is_skipped():
    # extinguish sits in a pocket that opens outside the sensing window: the local step serves assist while
    # extinguish is sensed and pending, and the verification says so.
    fire = LocalRequest("extinguish", (8, 5, 0), 0.0, priority=0)
    help_ = LocalRequest("assist", (5, 6, 0), 0.0, priority=1)
    walls = [Box((7, 4, 0), (7, 6, 0)), Box((8, 4, 0), (8, 4, 0)), Box((8, 6, 0), (8, 6, 0))]
    env = Environment((11, 11, 1), obstacle_boxes=walls, local_requests=[fire, help_],
                      global_requests={"goal": [(0, 0, 0)]})
    flight = fly(env, MissionSpec("F goal", None, 3, 1), (5, 5, 0), 0.6, 0.3, 60.0)
    result = flight.verification
    assert result["local_requests_served"][0]["name"] == "assist"
    assert result["local_requests_in_priority_order"] is False
    assert flight.of("served")[0]["more_urgent_pending"] == ["extinguish"]


# ---- the other missions ----------------------------------------------------------------------------------


@pytest.mark.parametrize(("formula", "visits"), [
    ("F(a & F(b & F c))", [[], ["a"], ["b"], ["c"]]),
    # The reverse order: the corridor passes a and b first (routes enter no other request cell, so those are
    # visits too), then the formula sends the vehicle back through b to a.
    ("F(c & F(b & F a))", [[], ["a"], ["b"], ["c"], ["b"], ["a"]]),
])
def test_narrow_passage_visits_the_requests_in_the_formulas_order(formula, visits):
    flight = flown("narrow_passage", formula=formula)
    result = flight.verification
    assert result["visits"] == visits
    assert result["mission_satisfied"] is True and result["mission_consistent"] is True
    assert result["plan_verified"] is True and flight.planner.finished
    assert flight.of("finished")[0]["reason"] == "decided"


@pytest.mark.parametrize("fallback", [False, True])
def test_trap_completes_on_a_shortest_path_without_a_live_lock(fallback):
    # With the Manhattan distance as the cost-to-go the cup live-locked the receding horizon (thesis figures
    # 7 and 8) and needed the fallback; on the obstacle-aware cost-to-go it flies around the cup.
    flight = flown("trap", fallback=fallback)
    assert flight.planner.finished and flight.verification["visits"] == [[], ["goal"]]
    assert not flight.of("livelock") and not flight.of("mode_switch")
    assert flight.verification["livelocks_detected"] == 0 == flight.verification["fallback_switches"]
    env = flight.planner.env
    cells = [cell_of(z, 1.0) for _, z, _ in flight.calls] + [(16, 7, 1)]
    entered = [c for c, d in zip(cells, cells[1:], strict=False) if c != d]
    assert len(entered) == env.shortest_path_length((2, 7, 1), (16, 7, 1))


def test_fine_area_is_flown_slowly_on_fine_cells_and_left_at_normal_speed():
    flight = flown("fine_area")
    env = flight.planner.env
    scenario = load(SCENARIOS / "fine_area.toml")
    assert flight.verification["visits"] == [[], ["a"], ["b"], ["c"]] and flight.planner.finished
    switches = [(e["previous"], e["mode"], e["reason"], tuple(e["cell"])) for e in flight.of("mode_switch")]
    assert switches == [("receding_horizon", "fine_resolution", "no_coarse_route", (5, 4, 2)),
                        ("fine_resolution", "receding_horizon", "left_fine_region", (8, 4, 2))]
    fine = [u for _, _, u in flight.updates if u.mode == "fine_resolution"]
    assert len(fine) == 1
    (route,) = fine
    assert route.h == pytest.approx(1.0 / 3.0) and route.v_max == scenario.vehicle.v_slow
    coarse = [coarse_of(c, 3) for c in route.cells]
    assert (6, 4, 2) in coarse and (7, 4, 2) in coarse and coarse[-1] == (8, 4, 2)
    after = [u for t, _, u in flight.updates if t > flight.of("mode_switch")[1]["t"] - 1e-9]
    assert after and all(u.h == 1.0 and u.v_max == scenario.vehicle.v_max for u in after)
    assert 0.0 < flight.fine_speed <= scenario.vehicle.v_slow * (1 + 1e-9)
    assert not flight.in_fine_obstacle
    assert env.fine_region((6, 4, 2)) is not None


def test_fine_area_has_no_way_without_the_resolver():
    flight = flown("fine_area", fine_resolution=False)
    assert not flight.planner.finished
    assert flight.verification["visits"] == [[], ["a"]]
    assert flight.of("no_route") and not flight.of("mode_switch")


# ---- every route of every mission ------------------------------------------------------------------------


def _free_at(env: Environment, cell, h: float) -> bool:
    coarse = cell_of(cell_center(cell, h), env.cell_size)
    if env.is_free(coarse):
        return True
    region = env.fine_region(coarse)
    if region is None or not math.isclose(h * region.refinement, env.cell_size):
        return False
    return tuple(c - k * region.refinement for c, k in zip(cell, coarse, strict=True)) not in region.obstacles


@pytest.mark.parametrize("name", MISSIONS)
def test_every_route_starts_at_z_and_runs_through_free_cells(name):
    flight = flown(name, vehicle="double_integrator" if name == "surveillance" else "perfect")
    env = flight.planner.env
    assert len(flight.updates) > 5
    for _, z, update in flight.updates:
        assert update.cells[0] == cell_of(z, update.h)
        assert all(_free_at(env, c, update.h) for c in update.cells), update
        assert all(manhattan(a, b) == 1 for a, b in pairwise(update.cells))
        assert update.mode in {m.value for m in PlannerMode}


@pytest.mark.parametrize("name", MISSIONS)
def test_replan_latency_is_recorded(name):
    flight = flown(name, vehicle="double_integrator" if name == "surveillance" else "perfect")
    result = flight.verification
    replans = flight.of("replan")
    assert len(replans) == result["replans"] > 0
    assert all(e["latency_ms"] is not None and e["latency_ms"] > 0 for e in replans)
    assert 0 < result["replan_latency_p50_ms"] <= result["replan_latency_p99_ms"]


@pytest.mark.parametrize("name", MISSIONS)
def test_the_event_log_alone_verifies_the_run(name):
    # The runtime can check a run from events.jsonl: the visit events, L(start) first.
    flight = flown(name, vehicle="double_integrator" if name == "surveillance" else "perfect")
    visits = [e["labels"] for e in flight.of("visit")]
    assert flight.of("visit")[0]["start"] is True
    checked = verify_visits(flight.planner.mission.formula, visits)
    result = flight.verification
    assert checked == {k: result[k] for k in ("mission_consistent", "mission_satisfied")}
    plan = flight.of("plan")[0]
    # a lasso: a cycle, or a hold reading the empty letter for ever (the co-safe missions: nothing is left)
    assert plan["verified"] is True and bool(plan["cycle"]) != plan["holds"]
    assert plan["holds"] is (name in ("narrow_passage", "fine_area", "trap"))


# ---- the planner's rules on a small world ----------------------------------------------------------------

OPEN = Environment((9, 9, 1), global_requests={"goal": [(8, 4, 0)]},
                   local_requests=[LocalRequest("help", (4, 7, 0), 5.0, 9.0)])


def _planner(mission: MissionSpec | None = None) -> MissionPlanner:
    return MissionPlanner(OPEN, mission or MissionSpec("F goal", None, 3, 1), (1, 4, 0), 0.6, 0.3)


def test_update_replans_on_a_new_cell_or_new_sensed_requests_and_otherwise_keeps_the_route():
    planner = _planner()
    first = planner.start(0.0)
    assert first.cells[0] == (1, 4, 0)
    same = cell_center((1, 4, 0))
    assert planner.update(0.1, same, same) is None  # same cell, nothing new
    moved = np.array([2.05, 4.5, 0.5])
    update = planner.update(0.2, moved, moved)
    assert update is not None and update.cells[0] == (2, 4, 0)
    assert planner.update(0.3, moved + [0.05, 0, 0], moved) is None
    appeared = planner.update(5.0, moved + [0.1, 0, 0], moved)  # help appears in range at 5 s
    assert appeared is not None and appeared.cells[-1] == (4, 7, 0)
    gone = planner.update(9.0, moved + [0.15, 0, 0], moved)  # and disappears at 9 s: back to the goal
    assert gone is not None and gone.cells[-1] != (4, 7, 0)
    assert [e["event"] for e in planner.events()].count("replan") == 4


def test_the_product_advances_only_when_the_vehicle_joins_z_in_the_request_cell():
    planner = _planner(MissionSpec("F goal", None, 3, 1))
    planner.start(0.0)
    p0 = planner.product_state
    near = cell_center((5, 4, 0))  # from here the goal is in the sensing window: the route ends in it
    assert planner.update(0.5, near, near).cells[-1] == (8, 4, 0)
    goal = cell_center((8, 4, 0))
    behind = cell_center((7, 4, 0))
    assert planner.update(1.0, goal, behind) is None  # z hovers in the goal cell, r is not there yet
    assert planner.product_state == p0 and not planner.finished
    assert planner.update(1.1, goal, goal) is None  # r arrived: the visit decides F goal
    assert planner.product_state != p0 and planner.finished
    events = planner.events()
    visit = [e for e in events if e["event"] == "visit"][-1]
    assert (visit["t"], visit["cell"], visit["labels"]) == (1.1, [8, 4, 0], ["goal"])
    assert events[-1]["event"] == "finished"


def test_planner_call_order_is_enforced():
    planner = _planner()
    with pytest.raises(PlanningError, match="start"):
        planner.update(0.0, cell_center((1, 4, 0)), cell_center((1, 4, 0)))
    planner.start(0.0)
    with pytest.raises(PlanningError, match="already"):
        planner.start(0.0)


@pytest.mark.parametrize(("formula", "error"), [
    ("F goal &", FormulaSyntaxError),
    ("F goal & F gaol", UnknownPropositionError),
    ("F goal & G !goal", EmptyLanguageError),
])
def test_a_bad_mission_is_rejected_when_the_planner_is_built(formula, error):
    with pytest.raises(error):
        _planner(MissionSpec(formula, None, 3, 1))


@pytest.mark.parametrize("changes", [
    {"formula": " "}, {"sensor_range": 0}, {"cycles": 0}, {"patience": 0}, {"fallback": 1},
    {"sensor_range": True}, {"local": 3},
])
def test_mission_spec_validates_its_fields(changes):
    base = {"formula": "F goal", "local": None, "sensor_range": 3, "cycles": 1}
    with pytest.raises(MissionSpecError):
        MissionSpec(**(base | changes))


@pytest.mark.parametrize(("formula", "visits", "consistent", "satisfied"), [
    (F8, [["photo"], ["upload"], ["photo"]], True, None),
    (F8, [["photo"], ["photo"]], False, False),  # photo must be followed by upload
    (F8, [["photo"], ["upload"], ["upload"]], False, False),  # upload must be followed by photo
    ("F(a & F b)", [[], ["a"], ["b"]], True, True),
    ("F(a & F b)", [[], ["b"], ["a"]], True, None),  # b before a does not count: still undecided
])
def test_verify_visits_on_known_words(formula, visits, consistent, satisfied):
    expected = {"mission_consistent": consistent, "mission_satisfied": satisfied}
    assert verify_visits(formula, visits) == expected


# ---- the planner thread ----------------------------------------------------------------------------------


class FakeClock:
    """A clock that moves only when the thread waits or a fake planner works."""

    def __init__(self) -> None:
        self.now = 1000.0  # s

    def __call__(self) -> float:
        return self.now


class FakePlanner:
    """Records when it is called; `work` (s) is how long each call takes on the fake clock."""

    def __init__(self, clock: FakeClock, work: dict[int, float], calls: int) -> None:
        self.clock = clock
        self.work = work
        self.calls = calls
        self.times: list[float] = []
        self.seen: list[float] = []
        self.finished = False
        self.holding = False
        self.done = threading.Event()

    def update(self, t, z, r):
        n = len(self.times)
        self.times.append(self.clock.now)
        self.seen.append(t)
        self.clock.now += self.work.get(n, 0.01)
        if len(self.times) == self.calls:
            self.done.set()
        return PlanUpdate(((n, 0, 0),), 1.0, 0.6, "receding_horizon") if n % 2 == 0 else None

    def events(self):
        return [{"t": self.seen[-1], "event": "replan", "n": len(self.times)}]


def _fake_thread(work: dict[int, float], calls: int) -> tuple[PlannerThread, FakePlanner, FakeClock]:
    clock = FakeClock()
    planner = FakePlanner(clock, work, calls)

    def wait(timeout: float) -> bool:
        clock.now += timeout
        return planner.done.is_set()

    thread = PlannerThread(planner, clock=clock, wait=wait)
    thread.set_state(3.25, [0.5, 0.5, 0.5], [0.5, 0.5, 0.5])
    return thread, planner, clock


def test_planner_thread_runs_on_absolute_deadlines():
    thread, planner, clock = _fake_thread({}, calls=6)
    t0 = clock.now
    thread.start()
    assert planner.done.wait(10.0)
    thread.stop(timeout=10.0)
    assert not thread.alive and thread.error is None
    np.testing.assert_allclose(np.array(planner.times) - t0, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6], atol=1e-9)
    assert planner.seen == [3.25] * 6  # the state the control loop wrote
    assert thread.missed == 0 and max(abs(x) for x in thread.lateness) < 1e-9
    version, latest = thread.latest()
    assert version == 3 and latest.cells == ((4, 0, 0),)  # calls 0, 2, 4 returned a route
    assert [e["n"] for e in thread.events()] == [1, 2, 3, 4, 5, 6] and thread.events() == []


def test_planner_thread_skips_the_deadlines_an_overrun_missed():
    thread, planner, clock = _fake_thread({2: 0.25}, calls=5)  # the third update takes 0.25 s
    t0 = clock.now
    thread.start()
    assert planner.done.wait(10.0)
    thread.stop(timeout=10.0)
    np.testing.assert_allclose(np.array(planner.times) - t0, [0.1, 0.2, 0.3, 0.6, 0.7], atol=1e-9)
    assert thread.missed == 2


def test_planner_thread_publishes_a_real_planners_route():
    planner = _planner()
    planner.start(0.0)
    thread = PlannerThread(planner)
    moved = np.array([2.05, 4.5, 0.5])
    thread.set_state(0.5, moved, moved)
    thread.start()
    try:
        version = thread.wait_for(0, timeout=10.0)
    finally:
        thread.stop()
    assert not thread.alive and thread.error is None
    assert version >= 1
    _, update = thread.latest()
    assert update.cells[0] == (2, 4, 0) and update.mode == "receding_horizon"
    assert thread.lateness and thread.updates >= 1
    assert any(e["event"] == "replan" for e in thread.events())


def test_a_cycle_that_never_returns_to_the_first_accepting_state_still_counts():
    """Two photo cells: after the first photo at (1,1,0) the vehicle settles into photo (9,1,0) <-> upload; each
    return of an accepting product state closes a cycle, not only a return of the first one met."""
    env = Environment((12, 3, 1), global_requests={"photo": [(1, 1, 0), (9, 1, 0)], "upload": [(11, 1, 0)]})
    mission = MissionSpec(formula="GF photo & G(photo -> X upload) & G(upload -> X photo)", local=None,
                          sensor_range=3, cycles=2)
    flight = fly(env, mission, (0, 1, 0), 0.6, 0.3, 200.0)
    v = flight.planner.verification()
    assert v["finished"] is True and v["cycles"] == 2
    assert v["mission_consistent"] is True
    assert [e["count"] for e in flight.events if e["event"] == "cycle"] == [1, 2]
