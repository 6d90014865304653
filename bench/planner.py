"""Planner benchmarks (issue "Receding-horizon LTL planner"): replan latency on surveillance, and scaling.

1. Surveillance: the mission planner flown to the end of its two cycles by a perfect-tracking stand-in vehicle
   (r = z, the kinematic model on the planner's routes, 5 ms ticks, the planner every 20th tick), so the figure
   is the planner's own cost; target p99 <= 10 ms. The same numbers come out of a run on the FMU in metrics.json
   (`replan_latency_p99_ms`).
2. Scaling on generated worlds (seeded): 50x50x10, 100x100x20 and 200x200x40 cells, 10 % obstacles, 20
   global requests and two local ones. Offline build (environment + transition system with its distance
   fields + product + energy): its time, its peak Python memory (tracemalloc) and the peak RSS of the
   process that ran it, each in a fresh child process; beside it, the same figures of the previous method
   (scipy's Dijkstra on a sparse face-adjacency graph, one float64 field per state of T), measured in the
   same run, and the figures issue 10 quotes for the code before it (100x100x20: 0.6 s, 177 MiB;
   200x200x40: 7.6 s, 646 MiB). Then the p99 of 300 local steps, and the first 30 of them done globally: a
   breadth-first search from the vehicle's cell over the whole grid (one copy of the grid; a product with
   the Büchi automaton would multiply it by the number of automaton states, so this baseline is a lower
   bound of the global cost). The replan p99 is wall time (what a run sees), with the thread's CPU time
   beside it (what a loaded machine does not inflate). Targets (issue 10): offline <= 10 s and <= 1 GiB,
   replan p99 <= 10 ms.
"""

from __future__ import annotations

import multiprocessing
import resource
import time
import tracemalloc
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from planner_controller.control.controller import RouteFollower, route_of
from planner_controller.control.interface import AsrInterface
from planner_controller.planning.environment import Environment, LocalRequest
from planner_controller.planning.planner import MissionPlanner
from planner_controller.planning.product import build_product
from planner_controller.planning.receding_horizon import local_step
from planner_controller.scenario import load

REPO = Path(__file__).resolve().parent.parent
SURVEILLANCE = REPO / "scenarios" / "surveillance.toml"
WORLDS = ((50, 50, 10), (100, 100, 20), (200, 200, 40))
BEFORE = {(100, 100, 20): (0.6, 177), (200, 200, 40): (7.6, 646)}  # s, MiB: issue 10, the code before it
FORMULA = "GF r0 & GF r1 & GF r2 & G(r0 -> X r1) & G(r1 -> X(!r0 U r2))"
REPLANS = 300
GLOBAL_REPLANS = 30  # of them also done globally (a search over the whole grid is slow on 200x200x40)
SENSOR_RANGE = 3


def surveillance_latency() -> tuple[float, float, int]:
    """Replan latency p50, p99 (ms) and the number of replans, over the whole surveillance mission."""
    s = load(SURVEILLANCE)
    planner = MissionPlanner(s.environment, s.mission, s.vehicle.start, s.vehicle.v_max, s.vehicle.v_slow)
    follower = RouteFollower(route_of(planner.start(0.0)), AsrInterface(), 0.005)
    k = 0
    while not planner.finished and k * 0.005 < s.run.duration:
        if k % 20 == 0 and k:
            plan = planner.update(k * 0.005, follower.z, follower.z)
            if plan is not None:
                follower.set_route(route_of(plan))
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


def previous_build(shape, picks, obstacles) -> None:
    """The offline build as it was before issue 10: one float64 distance field per state of T, by scipy's
    Dijkstra on a sparse face-adjacency graph whose request cells have no outgoing edge (the baseline)."""
    env = Environment(shape, obstacles=obstacles, global_requests={f"r{i}": [picks[i]] for i in range(20)})
    n = int(np.prod(shape))
    index = np.arange(n).reshape(shape)
    open_ = ~env.blocked
    leaves = open_.copy()
    for i in range(20):
        leaves[picks[i]] = False
    rows, cols = [], []
    for axis in range(3):
        lo, hi = [slice(None)] * 3, [slice(None)] * 3
        lo[axis], hi[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(lo), tuple(hi)
        rows += [index[a][leaves[a] & open_[b]], index[b][leaves[b] & open_[a]]]
        cols += [index[b][leaves[a] & open_[b]], index[a][leaves[b] & open_[a]]]
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = csr_matrix((np.ones(r.size), (r, c)), shape=(n, n))
    for u in [picks[22], *picks[:20]]:
        starts = [int(np.ravel_multi_index(v, shape)) for v in env.neighbours(u)]
        dijkstra(graph, directed=True, indices=starts, unweighted=True, min_only=True)


def _measure(method: str, shape, queue) -> None:
    """In a child process: time the build, then its tracemalloc peak in a second build; and the peak RSS."""
    _, _, picks, obstacles = world(shape)
    run = (lambda: build(shape, picks, obstacles)) if method == "new" else (
        lambda: previous_build(shape, picks, obstacles))
    started = time.perf_counter()
    run()
    seconds = time.perf_counter() - started
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    tracemalloc.start()
    run()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    queue.put((seconds, peak / 2**20, rss))


def offline(method: str, shape) -> tuple[float, float, float]:
    """(build s, tracemalloc peak MiB, peak RSS MiB) of a build in a fresh child process."""
    context = multiprocessing.get_context("spawn")
    queue = context.Queue()
    child = context.Process(target=_measure, args=(method, shape, queue))
    child.start()
    result = queue.get()
    child.join()
    return result


def scaling(shape: tuple[int, int, int]) -> dict[str, float]:
    rng, free, picks, obstacles = world(shape)
    env, product = build(shape, picks, obstacles)
    enabled = frozenset({"extinguish", "assist"})
    states = product.states
    local, cpu, global_ = [], [], []
    for n, i in enumerate(rng.choice(len(free), REPLANS)):
        cell = tuple(int(x) for x in free[i])
        p = states[int(rng.integers(len(states)))]
        c0, t0 = time.thread_time(), time.perf_counter()
        local_step(env, product, p, cell, SENSOR_RANGE, env.local_requests, enabled)
        t1, c1 = time.perf_counter(), time.thread_time()
        cpu.append(c1 - c0)
        local.append(t1 - t0)
        if n < GLOBAL_REPLANS:
            env.distance_field(cell)  # a breadth-first search from the cell over the whole grid
            global_.append(time.perf_counter() - t1)
    return {"local_p99_ms": float(np.percentile(local, 99)) * 1e3, "cpu_p99_ms": float(np.percentile(cpu, 99)) * 1e3,
            "global_p99_ms": float(np.percentile(global_, 99)) * 1e3, "states": len(states),
            "fields_mib": product.ts.fields.nbytes / 2**20}


def main() -> None:
    p50, p99, n = surveillance_latency()
    print(f"planner replan latency on surveillance ({n} replans, stand-in vehicle):")
    print(f"  p50 {p50:.2f} ms   p99 {p99:.2f} ms   target p99 <= 10 ms: {'meets' if p99 <= 10 else 'MISSES'}")
    print("planner scaling (10 % obstacles, 20 global + 2 local requests, sensor range 3); offline build in a "
          "fresh process: time, tracemalloc peak, peak RSS:")
    for shape in WORLDS:
        name = "x".join(map(str, shape))
        seconds, traced, rss = offline("new", shape)
        was_s, was_traced, was_rss = offline("previous", shape)
        r = scaling(shape)
        quoted = f"; issue 10 quotes {BEFORE[shape][0]} s, {BEFORE[shape][1]} MiB" if shape in BEFORE else ""
        ok = seconds <= 10.0 and rss <= 1024 and r["local_p99_ms"] <= 10.0
        print(f"  {name:>11}: offline {seconds:.2f} s, {traced:.0f} MiB traced, {rss:.0f} MiB RSS "
              f"(distance fields {r['fields_mib']:.0f} MiB) vs the previous method (its distance fields alone) "
              f"{was_s:.2f} s, "
              f"{was_traced:.0f} MiB traced, {was_rss:.0f} MiB RSS{quoted}")
        print(f"  {'':>11}  product states {r['states']}; replan p99 {r['local_p99_ms']:.2f} ms (CPU time "
              f"{r['cpu_p99_ms']:.2f} ms) vs global search "
              f"p99 {r['global_p99_ms']:.2f} ms (ratio {r['global_p99_ms'] / r['local_p99_ms']:.1f}x); targets "
              f"offline <= 10 s and <= 1 GiB RSS, replan p99 <= 10 ms: {'meets' if ok else 'MISSES'}")


if __name__ == "__main__":
    main()
