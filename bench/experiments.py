"""`experiments --quick` (and, with --full, the full `experiments`): wall and CPU time beside the issue's baselines
and beside the old scheduling, measured in the same rounds.

Each figure is a whole command, `python -m planner_controller experiments [--quick] ...`, from process start to
exit, into a fresh folder. The variants take turns within each round:

- "default": the command as shipped (every experiment's runs in one pool, the figures drawn by the workers, no
  PNGs of the runs' own);
- "old scheduling": `--schedule phased --run-figures`, the scheduling before issue 15 (E7 on its own after
  E1-E6, the report's figures drawn by the main process at the end, the runs behind the thesis's figures
  writing their own PNGs), the same-run baseline;
- "E1-E6 only": the default with `--only E1,E2,E3,E4,E5,E6`, the work the issue's baselines did: both were
  measured before E7 existed (the full one, 220 s for 381 runs, is docs/results as of 2026-12-13; E7 came two
  days later), so this is the like-for-like figure beside them;
- with --udp, "udp link": the default over `--link udp` (a plant process per FMU and worker).

Printed: the median wall time of each variant, its CPU time (the command's processes, workers, tuning and plant
processes included: on a loaded machine the steadier figure), the E1-E6 and E7 parts (results.json: each from
the command's start, or its phase's, to its last run), the wall time after the last run (the figures still
being drawn, the report; of the full run, the tuning's wall time too), the load average before and after, the
ratios, and the floor that the CPU time sets on the machine's cores (CPU seconds / cores). The
target is half the issue's baseline wall time: 15 s for --quick, 220 s for the full run, each beside the
command as shipped (E7 included) and beside "E1-E6 only". A full run takes minutes per variant on a 2-core
machine, so `make bench` runs the quick one only; `--full` adds the full one, `--full-variants default` flies
the full run with the default only.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner_controller.scenario import REPO_ROOT
from planner_controller.studies.experiments import results
from planner_controller.studies.experiments.e6 import E6
from planner_controller.studies.experiments.e7 import E7

BASELINE_S = {"quick": 15.0, "full": 220.0}  # s, the wall times (issue 15, "Benchmark")
BASELINE_RUNS = 381  # runs of the full baseline (E1-E6, before E7)
TARGET_RATIO = 2.0  # baseline / ours: half the time
WORKERS = 2  # worker processes of every command timed (the command's default, passed)
LIKE_FOR_LIKE = "E1-E6 only"  # the variant that does the baselines' work
VARIANTS = {
    "default": [],
    "old scheduling": ["--schedule", "phased", "--run-figures"],
    LIKE_FOR_LIKE: ["--only", "E1,E2,E3,E4,E5,E6"],
    "udp link": ["--link", "udp"],
}


def cpu_of_children() -> float:
    """CPU seconds (user + system) of this process's children that have been waited for, theirs included."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def experiments_time(variant: str, quick: bool, out: Path) -> dict[str, float]:
    """Wall time and CPU time (s, the command's processes) of one experiments command, and the wall time of its
    E1-E6 and E7 parts."""
    command = [sys.executable, "-m", "planner_controller", "experiments", *VARIANTS[variant], "--out", str(out),
               "--workers", str(WORKERS), *(["--quick"] if quick else [])]
    cpu = cpu_of_children()
    started = time.monotonic()
    done = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, check=False)
    wall = time.monotonic() - started
    cpu = cpu_of_children() - cpu
    if done.returncode not in (0, 1):  # 1: some run did not complete, which is a result, not a failure
        raise RuntimeError(f"experiments ({variant}) exited {done.returncode}: {done.stderr.strip()[-300:]}")
    r = results.load(out / "results.json")
    e6, e7 = r.of(E6), r.get(E7)
    e7_s = e7.wall_time_s if e7 else 0.0
    return {"wall_s": wall, "cpu_s": cpu, "e1_e6_s": r.wall_time_s, "e7_s": e7_s,
            "runs": r.run_count + (e7.run_count if e7 else 0),
            "last_run_s": r.wall_time_s + e7_s if "phased" in VARIANTS[variant] else max(r.wall_time_s, e7_s),
            "tuning_s": sum(t.wall_time_s for t in e6.tuning.kinds.values())}


def compare(quick: bool, rounds: int, variants: list[str], keep: Path | None = None) -> dict[str, dict[str, float]]:
    """Median figures per variant over `rounds` rounds, the variants taking turns within each round; `keep`: the
    commands' folders go there (and stay) instead of into a temporary folder."""
    found: dict[str, list[dict[str, float]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        where = keep or Path(tmp)
        for n in range(rounds):
            for variant in (variants if n % 2 == 0 else variants[::-1]):
                out = where / f"{'quick' if quick else 'full'}-{variant.replace(' ', '_')}-{n}"
                found[variant].append(experiments_time(variant, quick, out))
    return {v: {key: statistics.median(r[key] for r in runs) for key in runs[0]} for v, runs in found.items()}


def tail(f: dict[str, float]) -> float:
    """s of wall time after the last run of the command (the figures still being drawn, the report); phased,
    E7's part counts from its phase's start, after E1-E6's (the moment between is left out)."""
    return f["wall_s"] - f["last_run_s"]


def load() -> str:
    return "load average " + ", ".join(f"{x:.1f}" for x in os.getloadavg())


def verdict(baseline: float, ours: float) -> str:
    ratio = baseline / ours
    return f"{ratio:.2f}x, target >= {TARGET_RATIO:.1f}x: {'met' if ratio >= TARGET_RATIO else 'missed'}"


def show(name: str, figures: dict[str, dict[str, float]], rounds: int, loads: tuple[str, str]) -> None:
    ours = figures["default"]
    baseline = BASELINE_S[name]
    print(f"experiments{' --quick' if name == 'quick' else ''}, {WORKERS} workers, whole command, median of {rounds} "
          f"round(s) ({loads[0]} before, {loads[1]} after, on {os.cpu_count()} cores: a shared machine, noisy):")
    for variant, f in figures.items():
        print(f"  {variant:<16} {f['wall_s']:7.1f} s wall, {f['cpu_s']:7.1f} s CPU   (E1-E6 {f['e1_e6_s']:.1f} s, "
              f"E7 {f['e7_s']:.1f} s, {f['runs']:.0f} runs; after the last run: {tail(f):.1f} s of figures and "
              f"report{f'; the tuning took {tuning:.1f} s, beside the runs' if (tuning := f.get('tuning_s')) else ''})")
    print(f"  the issue's baseline {baseline:.0f} s / default {ours['wall_s']:.1f} s wall (E7 included, which the "
          f"baseline did not fly): {verdict(baseline, ours['wall_s'])}")
    if (same := figures.get(LIKE_FOR_LIKE)) is not None:
        print(f"  the issue's baseline {baseline:.0f} s / {LIKE_FOR_LIKE} {same['wall_s']:.1f} s wall (the same "
              f"experiments): {verdict(baseline, same['wall_s'])}")
    if name == "full":
        print(f"    (per run: {BASELINE_RUNS} runs then, {1e3 * baseline / BASELINE_RUNS:.0f} ms each; "
              f"{ours['runs']:.0f} now, {1e3 * ours['wall_s'] / ours['runs']:.0f} ms each)")
    print(f"  CPU floor: {ours['cpu_s']:.1f} s of CPU on {os.cpu_count()} cores is at least "
          f"{ours['cpu_s'] / (os.cpu_count() or 1):.1f} s of wall; the target is {baseline / TARGET_RATIO:.1f} s")
    for variant, f in figures.items():
        if variant != "default":
            print(f"  {variant} / default (same rounds): wall {f['wall_s'] / ours['wall_s']:.2f}x, "
                  f"CPU {f['cpu_s'] / ours['cpu_s']:.2f}x")


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(prog="python -m bench.experiments", description=__doc__.splitlines()[0])
    p.add_argument("--full", action="store_true", help="also the full experiments (many minutes per variant)")
    p.add_argument("--full-variants", default=f"default,old scheduling,{LIKE_FOR_LIKE}",
                   help=f"the variants of the full run, comma-separated (default,old scheduling,{LIKE_FOR_LIKE})")
    p.add_argument("--udp", action="store_true", help="the udp link as a variant too")
    p.add_argument("--rounds", type=int, default=1, help="rounds per variant (1)")
    p.add_argument("--keep", type=Path, help="keep the commands' experiment folders in this new folder")
    args = p.parse_args(argv)
    quick_variants = ["default", "old scheduling", LIKE_FOR_LIKE, *(["udp link"] if args.udp else [])]
    full_variants = [v.strip() for v in args.full_variants.split(",") if v.strip()]
    if "default" not in full_variants or any(v not in VARIANTS for v in full_variants):
        p.error(f"--full-variants: expected 'default' and any of {', '.join(VARIANTS)}, found {args.full_variants!r}")
    if args.keep is not None and args.keep.exists():
        p.error(f"--keep: expected a new folder, found {str(args.keep)!r}, which exists")
    out: dict[str, float] = {}
    for name in ("quick", "full") if args.full else ("quick",):
        before = load()
        figures = compare(name == "quick", args.rounds, quick_variants if name == "quick" else full_variants,
                          args.keep)
        show(name, figures, args.rounds, (before, load()))
        out.update({f"{name}_{v.replace(' ', '_')}_s": f["wall_s"] for v, f in figures.items()})
    return out


if __name__ == "__main__":
    main()
