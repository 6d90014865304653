"""The planner on seeded random worlds (issue 10): completion, flown / optimal path, replan latency.

Each world of tests/worlds.py (8-20 cells a side, 3-8 high; the six mission families in turn) is decided by the
oracle of tests/oracle.py, flown on the double-integrator FMU with `python -m planner_controller run`'s main
function over the in-process link, and judged by tests/flights.py (the property of tests/test_random_worlds.py
on bigger worlds). Printed: how many worlds are feasible and infeasible; the completion rate (feasible worlds
whose flight passes every check; target 100 %); the median and p95 of flown / optimal path length over the
feasible worlds with a nonzero optimum (targets <= 1.15 and <= 1.5); the vehicle's clearance, how close r came
to an obstacle or the grid's walls in each flight (0 is a collision); the p99 of every replan's latency
(events.jsonl; target <= 10 ms) beside the median of the runs' metrics.json `replan_latency_p99_ms`, and
beside the baseline of a global search from scratch, the oracle's own search over the whole product on the same
worlds; and every failure with its seed, so `--first-seed SEED --worlds 1 --out DIR` flies it again.

    python -m bench.random_worlds [--worlds 500] [--first-seed 1000] [--workers 2] [--out DIR] [--family F]

`python -m bench` flies the 500 of the six families in turn, then DEAD_END_WORLDS worlds of the dead-end
family (`--family dead_end`: one-cell dead ends with sharp turns and a request at each end).
"""

from __future__ import annotations

import argparse
import collections
import multiprocessing
import tempfile
import time
from pathlib import Path

import numpy as np

from plant_fmu import build
from tests.flights import Outcome, fly
from tests.worlds import DEAD_END, FAMILIES, world

WORLDS = 500
DEAD_END_WORLDS = 100
FIRST_SEED = 1000
TARGET_COMPLETION = 1.0
TARGET_RATIO_P50, TARGET_RATIO_P95 = 1.15, 1.5
TARGET_REPLAN_P99_MS = 10.0


def _one(job: tuple[int, str | None, str, str | None]) -> tuple[Outcome, float]:
    """Fly one seed (of one family, or of the seed's in turn); returns the outcome and the oracle's decision
    time (s)."""
    seed, family, fmu, out = job
    w = world(seed, family)
    started = time.perf_counter()
    w.verdict(tuple(r.cell for r in w.priority_order))
    oracle_s = time.perf_counter() - started
    if out is not None:
        folder = Path(out) / f"world{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        return fly(w, Path(fmu), folder), oracle_s
    with tempfile.TemporaryDirectory() as tmp:
        outcome = fly(w, Path(fmu), Path(tmp))
        outcome.folder = None  # deleted with the temporary folder
        return outcome, oracle_s


def _verdict(ok: bool) -> str:
    return "meets" if ok else "MISSES"


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(prog="python -m bench.random_worlds", description=__doc__.splitlines()[0])
    p.add_argument("--worlds", type=int, default=WORLDS)
    p.add_argument("--first-seed", type=int, default=FIRST_SEED)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", type=Path, help="keep the scenarios and run folders here (default: deleted)")
    p.add_argument("--family", choices=(*FAMILIES, DEAD_END),
                   help=f"fly this family only (default: the families {', '.join(FAMILIES)} in turn by seed)")
    args = p.parse_args(argv)
    fmu = build.build("double_integrator")
    seeds = range(args.first_seed, args.first_seed + args.worlds)
    jobs = [(seed, args.family, str(fmu), str(args.out) if args.out else None) for seed in seeds]
    started = time.monotonic()
    results = []
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool:
        for outcome, oracle_s in pool.imap_unordered(_one, jobs):  # a failure is printed as soon as it is known
            results.append((outcome, oracle_s))
            if outcome.problems:
                print(f"  [{len(results)}/{len(jobs)}] seed {outcome.world.seed} {outcome.world.family}: "
                      f"{outcome.problems[0]}", flush=True)
    results.sort(key=lambda r: r[0].world.seed)
    wall = time.monotonic() - started
    outcomes = [o for o, _ in results]
    oracle_ms = np.array([s for _, s in results]) * 1000.0

    feasible = [o for o in outcomes if o.verdict.feasible]
    infeasible = [o for o in outcomes if not o.verdict.feasible]
    unreachable = sum("not reachable" in o.verdict.reason for o in infeasible)
    refused = sum(not o.problems for o in infeasible)
    completed = sum(not o.problems for o in feasible)
    completion = completed / len(feasible) if feasible else float("nan")
    ratios = np.array([o.ratio for o in feasible if o.ratio is not None])
    replans = np.concatenate([o.replans_ms for o in feasible if o.replans_ms] or [np.empty(0)])
    run_p99 = [o.replan_p99_ms for o in feasible if o.replan_p99_ms is not None]

    print(f"random worlds{f' of the family {args.family}' if args.family else ''}: {len(outcomes)} seeds "
          f"{seeds.start}-{seeds.stop - 1}, double-integrator FMU, in-process "
          f"link, {args.workers} workers, {wall:.0f} s wall (timings from a shared machine: noisy)")
    print(f"  feasible {len(feasible)}   infeasible {len(infeasible)} (a request cell out of reach {unreachable}, "
          f"no accepting word {len(infeasible) - unreachable})")
    print(f"  infeasible refused with exit 2 and one line: {refused}/{len(infeasible)}")
    print(f"  completion (feasible flights passing every check): {completed}/{len(feasible)} = {100 * completion:.1f} %"
          f"   target {100 * TARGET_COMPLETION:.0f} %: {_verdict(completion >= TARGET_COMPLETION)}")
    if len(ratios):
        p50, p95 = np.percentile(ratios, 50), np.percentile(ratios, 95)
        print(f"  flown / optimal path (cells of z, {len(ratios)} flights): median {p50:.3f}   p95 {p95:.3f}   "
              f"targets <= {TARGET_RATIO_P50}: {_verdict(p50 <= TARGET_RATIO_P50)}, <= {TARGET_RATIO_P95}: "
              f"{_verdict(p95 <= TARGET_RATIO_P95)}   (baseline: the oracle's optimum, 1.000)")
    if len(replans):
        p99 = float(np.percentile(replans, 99))
        print(f"  replan latency p99 over {len(replans)} replans: {p99:.2f} ms   target <= {TARGET_REPLAN_P99_MS:g} ms "
              f"{_verdict(p99 <= TARGET_REPLAN_P99_MS)}   (the runs' metrics.json replan_latency_p99_ms: median "
              f"{np.median(run_p99):.2f} ms, max {np.max(run_p99):.2f} ms)")
    clear = np.array([o.clearance for o in feasible if o.clearance is not None])
    if len(clear):
        print(f"  clearance of r (closest it came to an obstacle or the grid's walls, per flight): min "
              f"{clear.min():.3f} m   p5 {np.percentile(clear, 5):.3f} m   median {np.median(clear):.3f} m")
    print(f"  baseline, a global search from scratch (the oracle's product BFS per world): median "
          f"{np.median(oracle_ms):.1f} ms   p95 {np.percentile(oracle_ms, 95):.1f} ms")
    families = collections.defaultdict(lambda: [0, 0, 0, 0])  # feasible, passed, infeasible, refused
    for o in outcomes:
        row = families[o.world.family]
        row[0 if o.verdict.feasible else 2] += 1
        row[1 if o.verdict.feasible else 3] += not o.problems
    print("  by family (feasible passed/all, infeasible refused/all): " + "   ".join(
        f"{name} {f[1]}/{f[0]}, {f[3]}/{f[2]}" for name, f in sorted(families.items())))
    failures = [o for o in outcomes if o.problems]
    print(f"  failures: {len(failures)}")
    for o in failures:
        print(f"    seed {o.world.seed} {o.world.family} {o.world.formula!r}: {o.problems[0]}"
              f"{f' (+{len(o.problems) - 1} more)' if len(o.problems) > 1 else ''}")
    return {"completion": completion, "failures": len(failures)}


if __name__ == "__main__":
    main()
