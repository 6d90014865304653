"""The Appendix-A routes of scenarios/routes/ and the scenarios the runtime tests fly on them: at another speed,
controller and gain, and the tracking-bound grid that tests/test_runtime.py flies a quarter of and
bench/asr_bound.py flies whole."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from planner_controller.scenario import Scenario, load

REPO = Path(__file__).resolve().parent.parent
ROUTES = sorted((REPO / "scenarios" / "routes").glob("[0-9][0-9]_*.toml"))


def route(pattern: str) -> Path:
    found = [p for p in ROUTES if pattern in p.stem]
    assert len(found) == 1, f"expected one route matching {pattern!r} in scenarios/routes, found {found}"
    return found[0]


def with_speed(path: Path, v_max: float, kind: str = "asr", k: float = 1.0) -> Scenario:
    """The scenario at another v_max, controller and time scale, with a duration long enough for it."""
    s = load(path)
    cells = len(s.route)
    duration = cells / (0.8 * v_max) + 15.0
    return dataclasses.replace(
        s,
        name=f"{s.name}-{kind}-v{v_max}-k{k}",
        vehicle=dataclasses.replace(s.vehicle, v_max=v_max, v_slow=min(s.vehicle.v_slow, v_max)),
        controller=s.controller.changed(kind, k=k),
        run=dataclasses.replace(s.run, duration=duration),
    )


BOUND_SPEEDS = (0.3, 0.6, 0.9, 1.4)
BOUND_GAINS = (1.0, 2.0)


def bound_routes(v_max: float, k: float) -> list[Path]:
    """The quarter of the routes flown at (v_max, k): the eight pairs rotate through the four quarters, so
    every route is flown twice and every speed over half the routes. `python -m bench.asr_bound` flies the
    whole grid (every route at every pair)."""
    offset = (2 * BOUND_SPEEDS.index(v_max) + BOUND_GAINS.index(k)) % 4
    return ROUTES[offset::4]
