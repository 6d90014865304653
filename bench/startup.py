"""The fixed cost of a `run`: from the process's start to its first tick, and from its last tick to its exit.

Target (issue 15, item 3): at most 0.5 s before the first tick and 0.3 s after the last, for
`python -m planner_controller run scenarios/routes/comparison.toml`. Each round starts the command as a user
would (a new interpreter, which starts its own plant process) and takes the time just before it is spawned and
just after it has exited; the run writes the Unix times at which its tick loop began and ended into
metrics.json (`loop_wall_clock_s`). Lean: `--no-figures --no-recording`, the run alone; default: with the
figures and recording.rrd, which are drawn after metrics.json. Beside them, measured in the same rounds: an
interpreter that does nothing (`python -c pass`), and one that imports numpy and fmpy, the floor of a plant
process's start-up. Medians over the rounds, with their range.

Where the time goes, in the same rounds: the two paths that a run overlaps. The plant's: a plant interpreter
started as a run starts it (planner_controller.flight.runtime.PlantProcess: `python -m plant_fmu --args-stdin`,
its command line handed over at once), from its spawn to its ready line (bound, FMU loaded). The controller's: a
new interpreter importing what a run imports before its first tick (the command line, the API, the runtime).
Last, whether the project's bytecode is compiled ahead (`make install`): an environment that forbids the
interpreter to write .pyc files (PYTHONDONTWRITEBYTECODE) otherwise compiles every module at every start.
"""

from __future__ import annotations

import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from planner_controller.flight.runtime import PlantProcess
from protocol.auth import new_key

REPO = Path(__file__).resolve().parent.parent
SCENARIO = REPO / "scenarios" / "routes" / "comparison.toml"
ROUNDS = 5
TARGET_BEFORE_S = 0.5
TARGET_AFTER_S = 0.3
LEAN = ("--no-figures", "--no-recording")
FMU = REPO / "build" / "fmu" / "quadrotor.fmu"  # the comparison route's plant
PACKAGES = ("planner_controller", "plant_fmu", "protocol")  # what `make install` compiles ahead: the Makefile's
# PACKAGES, which must name the same
RUN_IMPORTS = "import planner_controller.cli, planner_controller.api, planner_controller.flight.runtime"


def interpreter(code: str) -> float:
    """Wall time (s) of `python -c code`, from just before its spawn to just after its exit."""
    started = time.time()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.time() - started


def plant_boot() -> float:
    """Wall time (s) from the spawn of a plant interpreter, handed its command line at once, to its ready line."""
    process = PlantProcess(FMU, "lockstep", key=new_key(), single_session=True)
    started = time.time()
    process.start()
    ready = time.time()
    process.stop()
    return ready - started


def fresh_bytecode(source: Path) -> bool:
    """Whether the interpreter would load `source`'s cached .pyc instead of compiling it: a timestamp-based .pyc
    (PEP 552: magic, flags 0, the source's mtime and size) that matches the source as it is now."""
    try:
        header = Path(importlib.util.cache_from_source(str(source))).read_bytes()[:16]
    except OSError:
        return False
    stat = source.stat()
    return header == (importlib.util.MAGIC_NUMBER + bytes(4) + (int(stat.st_mtime) & 0xFFFFFFFF).to_bytes(4, "little")
                      + (stat.st_size & 0xFFFFFFFF).to_bytes(4, "little"))


def stale_bytecode(root: Path = REPO, packages: tuple[str, ...] = PACKAGES) -> tuple[int, list[str]]:
    """(modules of `packages` under `root`, those whose .pyc is missing or stale: compiled at every start)."""
    sources = sorted(path for package in packages for path in (root / package).rglob("*.py"))
    return len(sources), [str(source.relative_to(root)) for source in sources if not fresh_bytecode(source)]


def run(out: Path, *flags: str) -> tuple[float, float]:
    """(before the first tick, after the last tick), s, of one `run` of the comparison route into `out`."""
    command = [sys.executable, "-m", "planner_controller", "run", str(SCENARIO), "--out", str(out), *flags]
    started = time.time()
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True)
    exited = time.time()
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} exited {done.returncode}: {done.stderr.strip()}")
    (folder,) = out.iterdir()
    first, last = json.loads((folder / "metrics.json").read_text())["loop_wall_clock_s"]
    return first - started, exited - last


def row(name: str, samples: list[float], target: float | None = None) -> str:
    median = statistics.median(samples)
    text = f"  {name:<50} {median:6.3f} s   ({min(samples):.3f}-{max(samples):.3f})"
    if target is not None:
        text += f"   target <= {target:.1f} s: {'meets' if median <= target else 'MISSES'}"
    return text


def main() -> dict[str, float]:
    figures: dict[str, list[float]] = {name: [] for name in (
        "python -c pass", "python -c 'import numpy, fmpy'", "plant boot", "run imports", "lean before", "lean after",
        "default before", "default after")}
    load_before = os.getloadavg()[0]
    for _ in range(ROUNDS):
        figures["python -c pass"].append(interpreter("pass"))
        figures["python -c 'import numpy, fmpy'"].append(interpreter("import numpy, fmpy"))
        figures["plant boot"].append(plant_boot())
        figures["run imports"].append(interpreter(RUN_IMPORTS))
        for kind, flags in (("lean", LEAN), ("default", ())):
            with tempfile.TemporaryDirectory() as out:
                before, after = run(Path(out), *flags)
            figures[f"{kind} before"].append(before)
            figures[f"{kind} after"].append(after)
    print(f"run start-up and shut-down ({SCENARIO.name}, lockstep over UDP, medians of {ROUNDS} rounds, load average "
          f"{load_before:.2f} before, {os.getloadavg()[0]:.2f} after, on {os.cpu_count()} cores):")
    print(row("floor: python -c pass", figures["python -c pass"]))
    print(row("floor: python -c 'import numpy, fmpy'", figures["python -c 'import numpy, fmpy'"]))
    print(row("plant path: spawn to ready line", figures["plant boot"]))
    print(row("controller path: python -c 'import <a run>'", figures["run imports"]))
    print(row("start to first tick, --no-figures --no-recording", figures["lean before"], TARGET_BEFORE_S))
    print(row("last tick to exit, --no-figures --no-recording", figures["lean after"], TARGET_AFTER_S))
    print(row("start to first tick, default", figures["default before"], TARGET_BEFORE_S))
    print(row("last tick to exit, default (figures, recording)", figures["default after"]))
    floor = statistics.median(figures["python -c 'import numpy, fmpy'"])
    print(f"  start-up over the numpy+fmpy floor: {statistics.median(figures['lean before']) / floor:.2f}x")
    modules, stale = stale_bytecode()
    print(f"  bytecode compiled ahead: {modules - len(stale)} of {modules} modules of {', '.join(PACKAGES)}"
          + (f" (missing or stale: {', '.join(stale[:3])}{', ...' if len(stale) > 3 else ''}; `make install`)"
             if stale else ""))
    return {name: statistics.median(samples) for name, samples in figures.items()}


if __name__ == "__main__":
    main()
