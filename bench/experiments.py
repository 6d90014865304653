"""`experiments --quick` (and, with --full, the full `experiments`) over each batch link, side by side.

Each figure is a whole command, `python -m planner_controller experiments [--quick] --link LINK`, from
process start to exit, into a fresh folder: the udp link (a plant process per FMU and worker, what every
run flew over before the in-process default) is the baseline, measured in the same rounds, the links taking
turns. Printed: the median wall time of each link, the E1-E6 and E7 parts of it (results.json), and the ratio
udp / inproc; the target is half the udp time. The full run takes minutes per link (it tunes the gains
and flies hundreds of runs), so `make bench` runs the quick one only: `python -m bench.experiments --full`
adds the full one.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner_controller.engine import LINKS
from planner_controller.scenario import REPO_ROOT

TARGET_RATIO = 2.0  # udp / inproc wall time: half the time


def experiments_wall(link: str, quick: bool, out: Path) -> dict[str, float]:
    """Wall time (s) of one experiments command over `link`, and its E1-E6 and E7 parts."""
    command = [sys.executable, "-m", "planner_controller", "experiments", "--link", link, "--out", str(out),
               *(["--quick"] if quick else [])]
    started = time.monotonic()
    done = subprocess.run(command, cwd=REPO_ROOT, capture_output=True, text=True, check=False)
    wall = time.monotonic() - started
    if done.returncode not in (0, 1):  # 1: some run did not complete, which is a result, not a failure
        raise RuntimeError(f"experiments --link {link} exited {done.returncode}: {done.stderr.strip()[-300:]}")
    results = json.loads((out / "results.json").read_text())
    return {"wall_s": wall, "e1_e6_s": results["wall_time_s"], "e7_s": results["E7"]["wall_time_s"],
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
        print(f"  {link:<52} {f['wall_s']:7.1f} s   (E1-E6 {f['e1_e6_s']:.1f} s, E7 {f['e7_s']:.1f} s, "
              f"{f['runs']:.0f} runs)")
    print(f"  udp / inproc {ratio:.2f}x   target >= {TARGET_RATIO:.1f}x (half the time): "
          f"{'met' if ratio >= TARGET_RATIO else 'not met'}")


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
