"""The planner's modes as one state machine (thesis sections 5.3 and 5.4, Algorithm 2).

The planner (planner.py) holds the mode, one `Mode` value, and nothing else holds it: `RecedingHorizon`,
`GlobalFallback` (with the A* route it follows) or `FineResolution` (with the fine route it flies). The
route lives in the mode value, so a route without its mode, or a mode without its route, cannot be written.
The decisions are stateless policies: `livelock.LivelockPolicy` (with the detector's history in a
`LivelockMemory` that the planner owns and passes in) and `fine_resolution.fine_route` / `FineRoute.ends_in`.
The functions here are the transitions; the planner has one handler per mode, which calls them and logs
every switch as a `mode_switch` event (previous, mode, reason, cell).

Events. *replan*: a receding-horizon replan from coarse cell c (z entered a new cell, the sensed requests
changed, or a visit or a service was just made). *enter c*: z entered coarse cell c, not the route's goal
cell. *arrive*: z and the vehicle r are both in the goal cell of the route (z waits there for r; a visit or a
service follows). A fine route or a fallback route that has a goal ends in it, so an arrival always leaves
those modes.

Transition table (RH receding horizon, FR fine resolution, GF global fallback; the numbers are the order
in which the guards of one mode and event are tried, the first that holds wins):

    mode  event           guard                                                     next  mode_switch reason
    RH    replan          1. fine resolution on, the plan short of the cost-to-go,   FR    no_coarse_route
                             and the route of `resolve` scores below the plan
    RH    replan          2. the detector fires with no episode open, the fallback   GF    the detector's:
                             on, a heading p' and an A* route to cell(p') exist             no_progress,
                                                                                            repeated_state,
                                                                                            no_local_route
    RH    replan          3. otherwise (a `livelock` event may still be logged)      RH    -
    RH    enter c         -                                                          RH    - (a replan follows)
    FR    enter/arrive c  1. c is the fine route's coarse target                     RH    left_fine_region
    FR    enter c         2. otherwise                                               FR    - (no replan)
    GF    enter/arrive c  1. c is the route's goal cell(p')                          RH    route_done
    GF    enter/arrive c  2. J(c, p) and the rest of the route (steps + V(p')) both  RH    left_trap
                             strictly below the episode's cost-to-go
    GF    enter c         3. otherwise, c on the route                               GF    - (no replan)
    GF    enter c         4. otherwise, c off the route: A* replanned from c         GF    - (a replan event)

Precedence. On one step, *arrive* comes first: the mode is left, then the visit or the service is made (the
product state advances, the detector forgets the leg), then the receding horizon replans. On one replan the
fine route is tried first: when it is taken the live-lock detector does not see the plan; otherwise the
detector sees it, and a fallback it starts wins over the coarse plan's own route, hold or `no_route`. The
`livelock` event comes before the `mode_switch` it causes. A replan happens only in the receding horizon:
the fine route and the fallback route are flown to their exit without reacting to local requests.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import ClassVar

from planner_controller.grid import Cell
from planner_controller.planning.fine_resolution import FineRoute
from planner_controller.planning.livelock import Episode, FallbackRoute, LivelockMemory, LivelockPolicy
from planner_controller.planning.product import PlanningError, ProductState
from planner_controller.planning.receding_horizon import LocalPlan


class PlannerMode(Enum):
    """What produces the routes the controller flies."""

    RECEDING_HORIZON = "receding_horizon"  # the local step (receding_horizon.py)
    GLOBAL_FALLBACK = "global_fallback"  # an A* route out of a live-lock (livelock.py)
    FINE_RESOLUTION = "fine_resolution"  # a route of fine cells through a fine region (fine_resolution.py)


@dataclass(frozen=True)
class ModeSwitch:
    """A change of planner mode, for the planner to log as an event."""

    previous: PlannerMode
    mode: PlannerMode
    reason: str  # a short reason code, e.g. "no_progress", "left_trap", "route_done"
    cell: Cell  # the vehicle's coarse cell when it switched


@dataclass(frozen=True)
class RecedingHorizon:
    """The receding horizon plans every route (the default mode)."""

    kind: ClassVar[PlannerMode] = PlannerMode.RECEDING_HORIZON


@dataclass(frozen=True)
class GlobalFallback:
    """A global A* route out of a live-lock is followed."""

    fallback: FallbackRoute
    kind: ClassVar[PlannerMode] = PlannerMode.GLOBAL_FALLBACK


@dataclass(frozen=True)
class FineResolution:
    """A fine route through a fine-resolution region is flown, at the slow speed."""

    route: FineRoute
    kind: ClassVar[PlannerMode] = PlannerMode.FINE_RESOLUTION


Mode = RecedingHorizon | GlobalFallback | FineResolution
RECEDING_HORIZON = RecedingHorizon()


@dataclass(frozen=True)
class Transition:
    """The mode after an event, the switch to log (None when the mode's kind stays), and the live-lock
    episode the event started (a `livelock` event, logged before the switch)."""

    mode: Mode
    switch: ModeSwitch | None = None
    episode: Episode | None = None


def _switch(previous: Mode, mode: Mode, reason: str, cell: Cell) -> Transition:
    return Transition(mode, ModeSwitch(previous.kind, mode.kind, reason, cell))


def on_replan(mode: Mode, cell: Cell, p: ProductState, plan: LocalPlan, fine: FineRoute | None,
              livelock: LivelockPolicy, memory: LivelockMemory) -> Transition:
    """The receding horizon's replan in `cell` gave `plan`, and `fine` is the fine route that beats it (None
    when fine resolution is off or none does: `fine_resolution.fine_route`). The rows *receding horizon ×
    replan* of the table, in their precedence; `memory` is updated only when the detector sees the plan."""
    if not isinstance(mode, RecedingHorizon):
        raise PlanningError(f"a receding-horizon replan in mode {mode.kind.value}")
    if fine is not None:
        return _switch(mode, FineResolution(fine), "no_coarse_route", cell)
    episode, fallback = livelock.watch(memory, cell, p, plan)
    if fallback is None:
        return Transition(mode, None, episode)
    assert episode is not None  # a fallback route belongs to the episode that started it
    return Transition(GlobalFallback(fallback), ModeSwitch(mode.kind, PlannerMode.GLOBAL_FALLBACK,
                                                           episode.reason.value, cell), episode)


def on_cell(mode: Mode, cell: Cell, p: ProductState, livelock: LivelockPolicy, memory: LivelockMemory) -> Transition:
    """The vehicle's coarse cell is `cell` (z entered it, or z and r arrived in the goal there), the product in
    state p: the exits of the fine resolution and of the fallback (the table's *enter* and *arrive* rows). On
    leaving the fallback the detector resumes from the cost-to-go there (`memory`)."""
    if isinstance(mode, FineResolution):
        if mode.route.ends_in(cell):
            return _switch(mode, RECEDING_HORIZON, "left_fine_region", cell)
        return Transition(mode)
    if isinstance(mode, GlobalFallback):
        leave = livelock.leave(mode.fallback, cell, p)
        if leave is None:
            return Transition(mode)
        memory.resume(leave.cost_to_go)
        return _switch(mode, RECEDING_HORIZON, leave.reason, cell)
    return Transition(mode)


def follow(mode: GlobalFallback, cell: Cell, livelock: LivelockPolicy) -> tuple[GlobalFallback, tuple[Cell, ...]]:
    """The fallback from `cell` on, and the rest of its route: the same mode while `cell` is on the route, else
    the mode with the A* route replanned from `cell` (the table's last row)."""
    fallback, cells = livelock.follow(mode.fallback, cell)
    return (mode if fallback is mode.fallback else GlobalFallback(fallback)), cells
