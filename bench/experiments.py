"""`experiments --quick` (and, with --full, the full `experiments`) over each batch link, side by side.

Each figure is a whole command, `python -m planner_controller experiments [--quick] --link LINK`, from process start
to exit, into a fresh folder: the udp link (a plant process per FMU and worker, what every run flew over before the
in-process default) is the baseline, measured in the same rounds, the links taking turns. Printed: the median wall
time of each link, its CPU time (the command's processes, workers and plant processes included: on a loaded machine
the steadier figure), the E1-E6 and E7 parts of the wall time (results.json), and the ratios udp / inproc; the
target is half the udp wall time. The full run takes minutes per link (it tunes the gains and flies hundreds of
runs), so `make bench` runs the quick one only: `python -m bench.experiments --full` adds the full one.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner_controller.engine import LINKS
from planner_controller.scenario import REPO_ROOT

TARGET_RATIO = 2.0  # udp / inproc wall time: half the time


def cpu_of_children() -> float:
    """CPU seconds (user + system) of this process's children that have been waited for, theirs included."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def experiments_wall(link: str, quick: bool, out: Path) -> dict[str, float]:
    """Wall time and CPU time (s, the command's processes: workers and plants included) of one experiments
    command over `link`, and the wall time of its E1-E6 and E7 parts."""
    command = [sys.executable, "-m", "planner_controller", "experiments", "--link", link, "--out", str(out),
               *(["--quick"] if quick else [])]
    cpu = cpu_of_children()
    started = time.monotonic()
    done = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, check=False)
    wall = time.monotonic() - started
    cpu = cpu_of_children() - cpu
    if done.returncode not in (0, 1):  # 1: some run did not complete, which is a result, not a failure
        raise RuntimeError(f"experiments --link {link} exited {done.returncode}: {done.stderr.strip()[-300:]}")
    results = json.loads((out / "results.json").read_text())
    return {"wall_s": wall, "cpu_s": cpu, "e1_e6_s": results["wall_time_s"], "e7_s": results["E7"]["wall_time_s"],
            "runs": results["run_count"] + results["E7"]["run_count"]}


def compare(quick: bool, rounds: int) -> dict[str, dict[str, float]]:
    """Median figures per link over `rounds` rounds, the links taking turns within each round."""
    found: dict[str, list[dict[str, float]]] = {link: [] for link in LINKS}
    with tempfile.TemporaryDirectory() as tmp:
        for n in range(rounds):
            for link in (LINKS if n % 2 == 0 else LINKS[::-1]):
                found[link].append(experiments_wall(link, quick, Path(tmp) / f"{link}-{n}"))
    return {link: {key: statistics.median(r[key] for r in runs) for key in runs[0]} for link, runs in found.items()}


def show(name: str, figures: dict[str, dict[str, float]], rounds: int) -> None:
    udp, inproc = figures["udp"], figures["inproc"]
    ratio = udp["wall_s"] / inproc["wall_s"]
    print(f"experiments{' --quick' if name == 'quick' else ''}, 2 workers, whole command, median of {rounds} "
          f"round(s) (a shared machine: noisy):")
    for link, f in (("udp (baseline: a plant process per FMU and worker)", udp), ("inproc (the default)", inproc)):
        print(f"  {link:<52} {f['wall_s']:7.1f} s wall, {f['cpu_s']:7.1f} s CPU   (E1-E6 {f['e1_e6_s']:.1f} s, "
              f"E7 {f['e7_s']:.1f} s, {f['runs']:.0f} runs)")
    print(f"  udp / inproc: wall {ratio:.2f}x, CPU {udp['cpu_s'] / inproc['cpu_s']:.2f}x   target >= "
          f"{TARGET_RATIO:.1f}x on wall time (half the time): {'met' if ratio >= TARGET_RATIO else 'not met'}")


def main(argv: list[str] | None = None) -> dict[str, float]:
    p = argparse.ArgumentParser(prog="python -m bench.experiments", description=__doc__.splitlines()[0])
    p.add_argument("--full", action="store_true", help="also the full experiments (minutes per link)")
    p.add_argument("--rounds", type=int, default=1, help="rounds per link (1)")
    args = p.parse_args(argv)
    out: dict[str, float] = {}
    for name in ("quick", "full") if args.full else ("quick",):
        figures = compare(name == "quick", args.rounds)
        show(name, figures, args.rounds)
        out.update({f"{name}_{link}_s": f["wall_s"] for link, f in figures.items()})
    return out


if __name__ == "__main__":
    main()
