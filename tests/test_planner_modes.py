"""The planner's modes as one state machine (planner_controller/planning/modes.py): every row of its transition table is
taken by a constructed situation, with its guard and precedence; the policies keep no hidden state."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from planner_controller.control.controller import RouteFollower, route_of
from planner_controller.control.interface import AsrInterface
from planner_controller.grid import cell_center
from planner_controller.planning.environment import Box, Environment, FineRegion
from planner_controller.planning.fine_resolution import FineRoute, fine_route
from planner_controller.planning.livelock import (
    Episode,
    FallbackRoute,
    LivelockDetector,
    LivelockMemory,
    LivelockPolicy,
    LivelockReason,
)
from planner_controller.planning.mission import MissionSpec
from planner_controller.planning.modes import (
    RECEDING_HORIZON,
    FineResolution,
    GlobalFallback,
    PlannerMode,
    RecedingHorizon,
    follow,
    on_cell,
    on_replan,
)
from planner_controller.planning.planner import MissionPlanner
from planner_controller.planning.product import PlanningError, build_product
from planner_controller.planning.receding_horizon import Choice, LocalPlan, TargetKind, cost_to_go, local_step

DT = 0.005  # s, the control tick
PLANNER_EVERY = 20  # ticks: the planner's period of 0.1 s

# A corridor along x with the goal at its end: J(c, p0) = 9 - x.
CORRIDOR = Environment((10, 3, 1), global_requests={"goal": [(9, 1, 0)]})
START = (0, 1, 0)
PRODUCT = build_product(CORRIDOR, START, "F goal")
P0 = PRODUCT.initial_state()
HEADING = cost_to_go(PRODUCT, P0, START)[1]
ROUTE = tuple((x, 1, 0) for x in range(10))
EPISODE = Episode(START, P0, LivelockReason.NO_PROGRESS, 5.0)
FALLBACK = FallbackRoute(ROUTE, HEADING, EPISODE)

# A wall at x = 4 with one fine-resolution cell in it (a slot at refinement 2) and a coarse gap at y = 6, out of
# the sensing window of the start (tests/test_fine_resolution.py): with fine resolution the planner flies the
# slot; without it the receding horizon live-locks in front of the wall and the fallback takes the gap.
SLOT = FineRegion((4, 1, 0), 2, frozenset({(0, 1, 0), (1, 1, 0), (0, 0, 1), (1, 0, 1), (0, 1, 1), (1, 1, 1)}))
WALL = Environment((9, 7, 1), obstacle_boxes=[Box((4, 0, 0), (4, 0, 0)), Box((4, 2, 0), (4, 5, 0))],
                   global_requests={"goal": [(5, 1, 0)]}, fine_regions=[SLOT])
WALL_START = (2, 1, 0)


def _plan(cost: float, target=(1, 1, 0), kind=TargetKind.BOUNDARY) -> LocalPlan:
    return LocalPlan((START, target), Choice(kind, target, HEADING, None, cost, cost))


def _memory_about_to_repeat(policy: LivelockPolicy) -> LivelockMemory:
    """A detector that has seen (1, 1, 0) then (2, 1, 0): a plan in (1, 1, 0) again is a repeated state."""
    memory = LivelockMemory(LivelockDetector())
    assert policy.watch(memory, (1, 1, 0), P0, _plan(8)) == (None, None)
    assert policy.watch(memory, (2, 1, 0), P0, _plan(7)) == (None, None)
    return memory


def _fine_route(target=(2, 1, 0)) -> FineRoute:
    choice = Choice(TargetKind.BOUNDARY, target, HEADING, None, 1.0, 1.0)
    return FineRoute(((2, 2, 0), (3, 2, 0), (4, 2, 0)), 2, 0.5, target, choice)


# ---- receding horizon x replan ------------------------------------------------------------------------------


def test_replan_with_a_cheaper_fine_route_enters_fine_resolution_before_the_detector_sees_the_plan() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = _memory_about_to_repeat(policy)
    before = copy.deepcopy(memory)
    fine = _fine_route()
    step = on_replan(RECEDING_HORIZON, (1, 1, 0), P0, _plan(8), fine, policy, memory)
    assert step.mode == FineResolution(fine) and step.episode is None
    assert step.switch == dataclasses.replace(step.switch, previous=PlannerMode.RECEDING_HORIZON,
                                              mode=PlannerMode.FINE_RESOLUTION, reason="no_coarse_route")
    assert memory == before  # precedence: the fine route wins, the detector never saw this plan
    # without the fine route the same replan is the repetition the detector was waiting for
    step = on_replan(RECEDING_HORIZON, (1, 1, 0), P0, _plan(8), None, policy, memory)
    assert step.mode.kind is PlannerMode.GLOBAL_FALLBACK


def test_a_live_lock_with_a_fallback_route_wins_over_the_coarse_plan() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = _memory_about_to_repeat(policy)
    step = on_replan(RECEDING_HORIZON, (1, 1, 0), P0, _plan(8), None, policy, memory)
    assert isinstance(step.mode, GlobalFallback)
    assert step.episode is not None and step.episode.reason is LivelockReason.REPEATED_STATE
    assert (step.switch.previous, step.switch.mode, step.switch.reason, step.switch.cell) == (
        PlannerMode.RECEDING_HORIZON, PlannerMode.GLOBAL_FALLBACK, "repeated_state", (1, 1, 0))
    assert step.mode.fallback.route[0] == (1, 1, 0) and step.mode.fallback.goal == (9, 1, 0)
    assert memory.open == step.episode and memory.episodes == [step.episode]


def test_a_live_lock_without_the_fallback_stays_in_the_receding_horizon() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT, fallback=False)
    memory = _memory_about_to_repeat(policy)
    step = on_replan(RECEDING_HORIZON, (1, 1, 0), P0, _plan(8), None, policy, memory)
    assert step.mode is RECEDING_HORIZON and step.switch is None  # a `livelock` event, no switch
    assert step.episode is not None and step.episode.reason is LivelockReason.REPEATED_STATE
    assert memory.open == step.episode  # the episode stays open: the next alarms are not counted again
    assert on_replan(RECEDING_HORIZON, (2, 1, 0), P0, _plan(8), None, policy, memory).episode is None


def test_an_ordinary_replan_keeps_the_receding_horizon() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = LivelockMemory(LivelockDetector())
    plan = local_step(CORRIDOR, PRODUCT, P0, START, 3)
    step = on_replan(RECEDING_HORIZON, START, P0, plan, None, policy, memory)
    assert step.mode is RECEDING_HORIZON and step.switch is None and step.episode is None


@pytest.mark.parametrize("mode", [FineResolution(_fine_route()), GlobalFallback(FALLBACK)], ids=["fine", "fallback"])
def test_only_the_receding_horizon_replans(mode) -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    with pytest.raises(PlanningError, match="receding-horizon replan"):
        on_replan(mode, START, P0, _plan(8), None, policy, LivelockMemory(LivelockDetector()))


# ---- fine resolution x enter / arrive -------------------------------------------------------------------------


def test_fine_resolution_is_left_in_its_coarse_target_only() -> None:
    policy, memory = LivelockPolicy(CORRIDOR, PRODUCT), LivelockMemory(LivelockDetector())
    mode = FineResolution(_fine_route(target=(5, 1, 0)))
    stay = on_cell(mode, (4, 1, 0), P0, policy, memory)
    assert stay.mode is mode and stay.switch is None
    leave = on_cell(mode, (5, 1, 0), P0, policy, memory)
    assert leave.mode is RECEDING_HORIZON
    assert (leave.switch.previous, leave.switch.mode, leave.switch.reason) == (
        PlannerMode.FINE_RESOLUTION, PlannerMode.RECEDING_HORIZON, "left_fine_region")


# ---- global fallback x enter / arrive -------------------------------------------------------------------------


def test_the_fallback_is_followed_while_the_cost_to_go_has_not_beaten_the_episode() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = LivelockMemory(LivelockDetector(), open=EPISODE, episodes=[EPISODE])
    mode = GlobalFallback(FALLBACK)
    for x in range(5):  # J = 9 - x >= 5: the guard fails, the mode stays
        step = on_cell(mode, (x, 1, 0), P0, policy, memory)
        assert step.mode is mode and step.switch is None
    assert memory.open is EPISODE


def test_the_fallback_hands_back_once_the_cost_to_go_and_the_rest_of_the_route_are_below_the_episode() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = LivelockMemory(LivelockDetector(), open=EPISODE, episodes=[EPISODE])
    step = on_cell(GlobalFallback(FALLBACK), (5, 1, 0), P0, policy, memory)  # J = 4 < 5, and 4 steps ahead
    assert step.mode is RECEDING_HORIZON
    assert (step.switch.previous, step.switch.mode, step.switch.reason, step.switch.cell) == (
        PlannerMode.GLOBAL_FALLBACK, PlannerMode.RECEDING_HORIZON, "left_trap", (5, 1, 0))
    assert memory.open is None and memory.detector.best == 4  # the detector resumes from J there


def test_the_fallback_off_its_route_only_leaves_when_the_route_ahead_is_below_the_episode() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = LivelockMemory(LivelockDetector(), open=EPISODE, episodes=[EPISODE])
    mode = GlobalFallback(FALLBACK)
    off = (5, 0, 0)  # J = 5 there: not below the episode's value; off the route, so no route ahead either
    assert on_cell(mode, off, P0, policy, memory).mode is mode
    followed, cells = follow(mode, off, policy)
    assert followed is not mode and cells[0] == off and cells[-1] == FALLBACK.goal
    assert followed.fallback.episode is EPISODE and followed.fallback.target == FALLBACK.target
    on_route, rest = follow(mode, (3, 1, 0), policy)
    assert on_route is mode and rest == ROUTE[3:]


def test_the_fallback_ends_at_its_goal() -> None:
    policy = LivelockPolicy(CORRIDOR, PRODUCT)
    memory = LivelockMemory(LivelockDetector(), open=EPISODE, episodes=[EPISODE])
    step = on_cell(GlobalFallback(FALLBACK), (9, 1, 0), P0, policy, memory)
    assert step.mode is RECEDING_HORIZON and step.switch.reason == "route_done"


def test_the_receding_horizon_has_no_exit_on_a_cell() -> None:
    step = on_cell(RECEDING_HORIZON, (9, 1, 0), P0, LivelockPolicy(CORRIDOR, PRODUCT),
                   LivelockMemory(LivelockDetector()))
    assert step.mode is RECEDING_HORIZON and step.switch is None and step.episode is None


# ---- the machine in the planner ---------------------------------------------------------------------------------


def _fly(env: Environment, mission: MissionSpec, start, t_max: float = 60.0, planner=None):
    """Fly with a perfect vehicle (r = z) until the mission finishes; returns the planner and its events."""
    planner = planner or MissionPlanner(env, mission, start, 1.0, 0.3, clock=lambda: 0.0)
    z0 = cell_center(start, env.cell_size)
    follower = RouteFollower(route_of(planner.start(0.0)), AsrInterface(), DT, z0=z0)
    events = planner.events()
    modes = [planner.mode]
    for k in range(round(t_max / DT)):
        if k and k % PLANNER_EVERY == 0:
            update = planner.update(k * DT, follower.z, follower.z.copy())
            if update is not None:
                assert update.mode == planner.mode.value  # the route is the current mode's
                follower.set_route(route_of(update))
            events += planner.events()
            modes.append(planner.mode)
            if planner.finished:
                break
        follower.tick(k * DT, follower.z.copy(), np.zeros(3))
    return planner, events, modes


def _switches(events):
    return [(e["previous"], e["mode"], e["reason"]) for e in events if e["event"] == "mode_switch"]


def test_the_planner_flies_the_slot_in_fine_resolution_and_replans_only_after_leaving_it() -> None:
    planner, events, _ = _fly(WALL, MissionSpec("F goal", None, 3, 1), WALL_START)
    assert planner.finished
    assert _switches(events) == [("receding_horizon", "fine_resolution", "no_coarse_route"),
                                 ("fine_resolution", "receding_horizon", "left_fine_region")]
    enter, leave = (events.index(e) for e in events if e["event"] == "mode_switch")
    inside = [e["event"] for e in events[enter + 1:leave]]
    assert inside == ["replan"]  # the fine route's own replan event; none while it is flown
    # arrive first: the goal (5, 1, 0) is the fine route's target, so the switch back precedes the visit
    assert events[leave + 1]["event"] == "visit" and events[leave + 1]["t"] == events[leave]["t"]


def test_the_planner_without_fine_resolution_live_locks_and_takes_the_fallback_through_the_gap() -> None:
    planner, events, _ = _fly(WALL, MissionSpec("F goal", None, 3, 1, fine_resolution=False), WALL_START)
    assert planner.finished
    switches = _switches(events)
    assert switches[0][:2] == ("receding_horizon", "global_fallback")
    assert switches[0][2] in {r.value for r in LivelockReason} and switches[1][0] == "global_fallback"
    first = next(e for e in events if e["event"] == "mode_switch")
    livelock = events[events.index(first) - 1]
    assert livelock["event"] == "livelock" and livelock["reason"] == first["reason"]  # logged before its switch
    result = planner.verification()
    assert result["fallback_switches"] == len(switches) and result["livelocks_detected"] >= 1


def test_without_the_fallback_a_live_lock_is_logged_and_the_mode_never_changes() -> None:
    mission = MissionSpec("F goal", None, 3, 1, fine_resolution=False, fallback=False)
    planner, events, modes = _fly(WALL, mission, WALL_START, t_max=20.0)
    assert any(e["event"] == "livelock" for e in events) and not _switches(events)
    assert set(modes) == {PlannerMode.RECEDING_HORIZON}


# ---- no hidden state ------------------------------------------------------------------------------------------


class _Recording:
    """A LivelockPolicy stand-in that records every call (its arguments copied before it runs) and answer."""

    def __init__(self, policy: LivelockPolicy) -> None:
        self.policy = policy
        self.calls: list[tuple[str, tuple, object]] = []

    def __getattr__(self, name: str):
        method = getattr(self.policy, name)

        def call(*args):
            before = copy.deepcopy(args)
            answer = method(*args)
            self.calls.append((name, before, copy.deepcopy((answer, args))))
            return answer

        return call


@pytest.mark.parametrize("fine_resolution", [False, True], ids=["fallback", "fine"])
def test_the_policies_keep_no_hidden_state(monkeypatch, fine_resolution: bool) -> None:
    """Replay every decision of a flight on a fresh policy, each from its recorded arguments alone: a policy
    that remembered anything between calls (a detector, an open episode, a mode) would answer differently."""
    mission = MissionSpec("F goal", None, 3, 1, fine_resolution=fine_resolution)
    planner = MissionPlanner(WALL, mission, WALL_START, 1.0, 0.3, clock=lambda: 0.0)
    recording = _Recording(planner._livelock)
    planner._livelock = recording
    fine_calls = []

    def recorded_fine_route(*args):
        answer = fine_route(*args)
        fine_calls.append((args[:2] + copy.deepcopy(args[2:]), answer))  # the world by reference, the rest copied
        return answer

    monkeypatch.setattr("planner_controller.planning.planner.fine_route", recorded_fine_route)
    _fly(WALL, mission, WALL_START, planner=planner)
    names = {name for name, _, _ in recording.calls}
    assert names == (set() if fine_resolution else {"watch", "leave", "follow"})  # fine first: no live-lock
    for name, args, (answer, args_after) in reversed(recording.calls):  # a new policy for each, last call first
        fresh = LivelockPolicy(WALL, planner.product, mission.fallback)
        again = copy.deepcopy(args)
        assert getattr(fresh, name)(*again) == answer, name
        assert again == args_after, name  # and it changes only the memory it is passed, as the original did
    fresh = LivelockPolicy(WALL, planner.product, mission.fallback)
    assert dataclasses.is_dataclass(fresh) and fresh.__dataclass_params__.frozen
    assert not any(isinstance(v, list | dict | set) for v in vars(fresh).values())
    assert any(answer is not None for _, answer in fine_calls) is fine_resolution  # asked only when it is on
    for args, answer in fine_calls:
        assert fine_route(*args) == answer
    assert not hasattr(fresh, "mode") and isinstance(planner._mode, RecedingHorizon | FineResolution | GlobalFallback)
    assert planner.mode is planner._mode.kind  # the planner's one mode value is the mode
