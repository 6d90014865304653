"""E6's tuned gains: the tuning command run per controller kind, or gains files given from outside."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from planner_controller.control.laws import THESIS_LAWS
from planner_controller.scenario import REPO_ROOT, ControllerSpec, ScenarioError, load_gains

TUNED_KINDS = THESIS_LAWS
TUNE_OBJECTIVE = "ramp"  # the thesis's own objective (section 6.2): independent of the E6 sweeps it feeds


@dataclass(frozen=True)
class Tuned:
    """What the tuning command gave for one controller kind."""

    kind: str  # a registered law's name
    controller: ControllerSpec | None  # None when tuning failed
    gains: Path | None  # the gains file it wrote
    log: Path | None  # its output
    wall_time_s: float
    error: str | None  # one line, when there are no tuned gains


def tuning_available() -> bool:
    """Whether this checkout has the tuning command (`python -m planner_controller tune`)."""
    return importlib.util.find_spec("planner_controller.studies.tune") is not None


def tune(kind: str, folder: Path) -> Tuned:
    """Run `python -m planner_controller tune --controller KIND --objective ramp` into folder/tune/KIND."""
    out = folder / "tune" / kind
    out.mkdir(parents=True)
    log = folder / "tune" / f"{kind}.log"
    command = [sys.executable, "-m", "planner_controller", "tune", "--controller", kind,
               "--objective", TUNE_OBJECTIVE, "--out", str(out)]
    started = time.monotonic()
    with open(log, "w") as f:
        code = subprocess.run(command, stdout=f, stderr=subprocess.STDOUT, cwd=REPO_ROOT, check=False)
    wall = time.monotonic() - started
    if code.returncode != 0:
        last = (log.read_text().strip().splitlines() or [""])[-1]
        return Tuned(kind, None, None, log, wall, f"tune exited with code {code.returncode}: {last}")
    for candidate in sorted(out.rglob("*.toml")):
        try:
            return Tuned(kind, load_gains(candidate), candidate, log, wall, None)
        except ScenarioError:
            continue  # not a gains file (a scenario, a report)
    return Tuned(kind, None, None, log, wall, f"tune wrote no gains file under {out}")


def given_gains(gains: Mapping[str, Path]) -> dict[str, Tuned]:
    """Tuned gains from existing gains files (kind -> file) instead of running the tuning command."""
    return {kind: Tuned(kind, load_gains(path), path, None, 0.0, None) for kind, path in gains.items()}
