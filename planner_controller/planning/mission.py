"""A mission's specification (`MissionSpec`) and its offline part, compiled once (`compile_mission`).

The specification is what a scenario's [mission] and [planner] sections say; building it imports no automata
library, so a scenario loads without Spot. `compile_mission` is the one place a mission's meaning is checked:
the caps of `bounded` first (before anything is computed past them), the formula's propositions, its Büchi
automaton (Spot), the product automaton with its energy (thesis Algorithm 1), the local specification's DFA
and the automaton of the negation that verification uses. The planner takes what it returns, so the run
builds the product once; `mission_field` says which field of a scenario a compile error concerns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from planner_controller.bounded import FIELD_CELLS, PRODUCT_EDGES, CapExceeded
from planner_controller.grid import Cell
from planner_controller.planning.environment import Environment

if TYPE_CHECKING:
    from planner_controller.planning.local_spec import LocalSpec
    from planner_controller.planning.product import Product

DEFAULT_PATIENCE = 8  # replans without a decrease of the cost-to-go that declare a live-lock (livelock.py)


class MissionSpecError(ValueError):
    """Mission parameters out of their range (the scenario loader checks them first, with field paths)."""


def _is_int(value: object, lo: int) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= lo


@dataclass(frozen=True)
class MissionSpec:
    """What a scenario's [mission] and [planner] sections ask of the planner."""

    formula: str  # global LTL formula over global request names (thesis formula 8)
    local: str | None  # regular expression over local request names, e.g. "(extinguish|assist)*"; None: all
    sensor_range: int  # cells: the sensing cube has a side of 2 * sensor_range + 1 cells
    cycles: int  # finish after this many returns to the first accepting product state
    fallback: bool = True  # the global A* fallback out of a live-lock (thesis 5.4)
    fine_resolution: bool = True  # the local plan resolver on refined grids (thesis 5.3)
    patience: int = DEFAULT_PATIENCE  # replans without a decrease of the cost-to-go that declare a live-lock

    def __post_init__(self) -> None:
        if not isinstance(self.formula, str) or not self.formula.strip():
            raise MissionSpecError(f"mission formula must be a non-empty string, found {self.formula!r}")
        if self.local is not None and not isinstance(self.local, str):
            raise MissionSpecError(f"local specification must be a string or None, found {self.local!r}")
        for name, lo in (("sensor_range", 1), ("cycles", 1), ("patience", 1)):
            if not _is_int(getattr(self, name), lo):
                found = getattr(self, name)
                raise MissionSpecError(f"mission {name} must be an integer >= {lo}, found {found!r}")
        for name in ("fallback", "fine_resolution"):
            if not isinstance(getattr(self, name), bool):
                raise MissionSpecError(f"planner {name} must be true or false, found {getattr(self, name)!r}")


@dataclass(frozen=True)
class CompiledMission:
    """The offline part of a mission, built once and handed to the planner."""

    product: Product  # P = T x B with its energy
    local: LocalSpec | None  # the local specification's automaton; None: every local request is enabled


def compile_mission(env: Environment, mission: MissionSpec, start: Cell) -> CompiledMission:
    """The product (with energy) and the local specification of a mission, within the caps.

    Raises bounded.CapExceeded, FormulaSyntaxError, UnknownPropositionError, EmptyLanguageError or
    LocalSpecError (all one line; `mission_field` names the field), or a WorldError for a bad start cell.
    """
    from planner_controller.planning.local_spec import LocalSpec  # the mission stack: Spot, automata-lib, networkx
    from planner_controller.planning.ltl import check_propositions, translate
    from planner_controller.planning.product import build_product

    check_propositions(mission.formula, env.global_requests)
    nodes, cells = len(env.global_request_cells()) + 1, math.prod(env.shape)  # the start and the requests
    FIELD_CELLS.check(nodes * cells, f"{nodes} x {cells} = ")  # before the product computes them
    states = len(translate(mission.formula).states)
    PRODUCT_EDGES.check(nodes**2 * states, f"{nodes}^2 x {states} = ")  # before the product is built
    product = build_product(env, start, mission.formula)
    names = {r.name for r in env.local_requests}
    local = None if mission.local is None else LocalSpec.compile(mission.local, names)
    translate(f"!({mission.formula})")  # the planner's and the verification's automaton of the negation
    return CompiledMission(product, local)


def mission_field(exc: Exception, env: Environment) -> tuple[str, str] | None:
    """The scenario field a `compile_mission` error concerns and what that field should hold; None for an
    error that is not one of the mission's (a bug of ours)."""
    from planner_controller.planning.local_spec import LocalSpecError
    from planner_controller.planning.ltl import (
        EmptyLanguageError,
        FormulaSyntaxError,
        SpecificationError,
        UnknownPropositionError,
    )

    if isinstance(exc, CapExceeded):
        return ("mission.local" if exc.subject == "local" else "mission.formula",
                "a specification within the planner's caps")
    if isinstance(exc, UnknownPropositionError):
        known = ", ".join(sorted(env.global_requests)) or "none"
        return "mission.formula", f"propositions of requests.global ({known})"
    if isinstance(exc, EmptyLanguageError):
        return "mission.formula", "a formula that some run of the environment satisfies"
    if isinstance(exc, LocalSpecError):
        return "mission.local", "a regular expression over the local request names"
    if isinstance(exc, FormulaSyntaxError | SpecificationError):
        return "mission.formula", "an LTL formula"
    return None
