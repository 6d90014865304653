"""Planner benchmarks (issue "Receding-horizon LTL planner"): replan latency on surveillance, and scaling.

1. Surveillance: the mission planner flown to the end of its two cycles by a perfect-tracking stand-in vehicle
   (r = z, the kinematic model on the planner's routes, 5 ms ticks, the planner every 20th tick), so the figure
   is the planner's own cost; target p99 <= 10 ms. The same numbers come out of a run on the FMU in metrics.json
   (`replan_latency_p99_ms`).
2. Scaling on generated worlds (seeded): 50x50x10 and 100x100x20 cells, 10 % obstacles, 20 global requests
   and two local ones. Offline build (environment + transition system + product + energy) time, and its peak
   Python memory (tracemalloc, in a second, traced build); the p99 of 300 local steps; and the same replan
   done globally: a Dijkstra from the vehicle's cell over the whole grid (one copy of the grid; a product with
   the Büchi automaton would multiply it by the number of automaton states, so this baseline is a lower
   bound of the global cost). Targets for 100x100x20: offline <= 10 s, replan p99 <= 20 ms.
"""

from __future__ import annotations

import time
import tracemalloc
from pathlib import Path

import numpy as np

from planner_controller.controller import RouteFollower
from planner_controller.environment import Environment, LocalRequest
from planner_controller.interface import AsrInterface
from planner_controller.planner import MissionPlanner
from planner_controller.product import build_product
from planner_controller.receding_horizon import local_step
from planner_controller.scenario import load

REPO = Path(__file__).resolve().parent.parent
SURVEILLANCE = REPO / "scenarios" / "surveillance.toml"
WORLDS = ((50, 50, 10), (100, 100, 20))
FORMULA = "GF r0 & GF r1 & GF r2 & G(r0 -> X r1) & G(r1 -> X(!r0 U r2))"
REPLANS = 300
SENSOR_RANGE = 3


def surveillance_latency() -> tuple[float, float, int]:
    """Replan latency p50, p99 (ms) and the number of replans, over the whole surveillance mission."""
    s = load(SURVEILLANCE)
    planner = MissionPlanner(s.environment, s.mission, s.vehicle.start, s.vehicle.v_max, s.vehicle.v_slow)
    follower = RouteFollower(planner.start(0.0).route(), AsrInterface(), 0.005)
    k = 0
    while not planner.finished and k * 0.005 < s.run.duration:
        if k % 20 == 0 and k:
            plan = planner.update(k * 0.005, follower.z, follower.z)
            if plan is not None:
                follower.set_route(plan.route())
        follower.tick(k * 0.005, follower.z, np.zeros(3))
        k += 1
    v = planner.verification()
    return v["replan_latency_p50_ms"], v["replan_latency_p99_ms"], v["replans"]


def world(shape: tuple[int, int, int], seed: int = 7):
    rng = np.random.default_rng(seed)
    blocked = rng.random(shape) < 0.10
    free = np.argwhere(~blocked)
    picks = [tuple(int(x) for x in free[i]) for i in rng.choice(len(free), 23, replace=False)]
    obstacles = frozenset(tuple(int(x) for x in c) for c in np.argwhere(blocked))
    return rng, free, picks, obstacles


def build(shape, picks, obstacles):
    env = Environment(shape, obstacles=obstacles, global_requests={f"r{i}": [picks[i]] for i in range(20)},
                      local_requests=(LocalRequest("extinguish", picks[20], 0.0, priority=0),
                                      LocalRequest("assist", picks[21], 0.0, priority=1)))
    return env, build_product(env, picks[22], FORMULA)


def scaling(shape: tuple[int, int, int]) -> dict[str, float]:
    rng, free, picks, obstacles = world(shape)
    started = time.perf_counter()
    env, product = build(shape, picks, obstacles)
    offline = time.perf_counter() - started
    tracemalloc.start()
    build(shape, picks, obstacles)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    enabled = frozenset({"extinguish", "assist"})
    states = product.states
    local, global_ = [], []
    for i in rng.choice(len(free), REPLANS):
        cell = tuple(int(x) for x in free[i])
        p = states[int(rng.integers(len(states)))]
        t0 = time.perf_counter()
        local_step(env, product, p, cell, SENSOR_RANGE, env.local_requests, enabled)
        t1 = time.perf_counter()
        env.distance_field(cell)  # scipy's Dijkstra from the cell over the whole grid
        t2 = time.perf_counter()
        local.append(t1 - t0)
        global_.append(t2 - t1)
    return {"offline_s": offline, "peak_mb": peak / 2**20, "local_p99_ms": float(np.percentile(local, 99)) * 1e3,
            "global_p99_ms": float(np.percentile(global_, 99)) * 1e3, "states": len(states)}


def main() -> None:
    p50, p99, n = surveillance_latency()
    print(f"planner replan latency on surveillance ({n} replans, stand-in vehicle):")
    print(f"  p50 {p50:.2f} ms   p99 {p99:.2f} ms   target p99 <= 10 ms: {'meets' if p99 <= 10 else 'MISSES'}")
    print("planner scaling (10 % obstacles, 20 global + 2 local requests, sensor range 3):")
    for shape in WORLDS:
        r = scaling(shape)
        name = "x".join(map(str, shape))
        verdict = ""
        if shape == WORLDS[-1]:
            ok = r["offline_s"] <= 10.0 and r["local_p99_ms"] <= 20.0
            verdict = f"   targets offline <= 10 s, replan p99 <= 20 ms: {'meets' if ok else 'MISSES'}"
        print(f"  {name:>11}: offline {r['offline_s']:.2f} s, peak {r['peak_mb']:.0f} MB, product states "
              f"{r['states']}; replan p99 {r['local_p99_ms']:.2f} ms vs global Dijkstra p99 "
              f"{r['global_p99_ms']:.2f} ms (ratio global/local {r['global_p99_ms'] / r['local_p99_ms']:.1f}x)"
              f"{verdict}")


if __name__ == "__main__":
    main()
