"""Fly one random world (tests/worlds.py) through the command line and judge the flight against the oracle
(tests/oracle.py): the property of issue 10 that tests/test_random_worlds.py and bench/random_worlds.py check.

The property. An infeasible mission exits 2 with exactly one line on stderr, which names the scenario file or
a field of it. A feasible one exits 0, and then, from the run folder:

- the word z read: the labels of the global request cells that z, the kinematic model the vehicle tracks,
  enters (from the trace; z moves between face-adjacent cells) is the word of the visit events in
  events.jsonl (both with repeats merged), and Spot accepts both: w followed by the empty letter for ever
  when the mission can complete by holding, else the lasso (w up to its first accepting visit) (the rest)^ω,
  with at least cycles + 1 accepting visits (tests/oracle.py); metrics.json says `mission_consistent`, and
  `mission_satisfied` (true when the mission completes by holding; not false for a recurrence, which no finite
  word satisfies alone);
- no collision: every z and every r of the trace lies in a free cell of the grid (the state that ends a run
  by a collision is not a row of the trace: the run's exit 1, status `collision`, says it);
- the flown path (cells z enters) is at least the oracle's optimal L (else the oracle's lower bound is not
  one) and at most 3 L; holding and waiting add no cells, so they are free. For the local family L is the
  optimum that also serves the local requests in the order the flight served them, every local request is
  served (all are in sight from the start), in priority order.

The run goes through `planner_controller.cli.main` in this process, over the in-process link.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from planner_controller import cli
from planner_controller.flight.runlog import read_trace
from tests.oracle import Verdict, accepting_visits, satisfies
from tests.worlds import CELL_SIZE, World

PATH_FACTOR = 3.0  # the flown path may be up to this many times the optimal one


@dataclass
class Outcome:
    """One world flown and judged."""

    world: World
    verdict: Verdict  # the oracle's, with the local requests served in priority order
    exit_code: int
    stderr: str
    problems: list[str] = field(default_factory=list)
    flown: int | None = None  # cells z entered
    optimal: float | None = None  # the oracle's bound for this flight (the served local requests included)
    replans_ms: list[float] = field(default_factory=list)  # latency of every replan (events.jsonl)
    replan_p99_ms: float | None = None  # metrics.json
    sim_time: float | None = None  # s, simulated time flown (metrics.json)
    clearance: float | None = None  # m, closest r came to an obstacle or the grid's walls (the trace)
    folder: Path | None = None

    @property
    def ratio(self) -> float | None:
        if self.flown is None or not self.optimal:
            return None
        return self.flown / self.optimal

    def report(self) -> str:
        """What went wrong, for an assertion message: the case and every problem, one per line."""
        head = (f"{self.world.describe()}\n  oracle: {'feasible' if self.verdict.feasible else 'infeasible'} "
                f"({self.verdict.reason}), optimal {self.verdict.optimal} cells; exit {self.exit_code}"
                f"{f', flown {self.flown} cells' if self.flown is not None else ''}"
                f"{f', run folder {self.folder}' if self.folder else ''}")
        return "\n".join([head, *(f"  - {p}" for p in self.problems)])


def fly(world: World, fmu: Path, out: Path, link: str = "inproc") -> Outcome:
    """Write the world's scenario into `out`, run it with `python -m planner_controller run`'s main function,
    and judge the flight (module docstring)."""
    verdict = world.verdict(tuple(r.cell for r in world.priority_order))
    duration = world.duration(verdict) if verdict.feasible else 10.0
    path = out / f"world{world.seed}_{world.family}.toml"
    path.write_text(world.toml(fmu, duration))
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        code = cli.main(["run", str(path), "--out", str(out / "runs"), "--link", link])
    outcome = Outcome(world, verdict, code, stderr.getvalue())
    if not verdict.feasible:
        _judge_refusal(outcome, path)
        return outcome
    folders = [line.split(":", 1)[1].strip() for line in stdout.getvalue().splitlines()
               if line.startswith("run folder:")]
    if folders:
        outcome.folder = Path(folders[0])
    if code != cli.EXIT_OK:
        lines = outcome.stderr.strip().splitlines()
        ended = ""
        if outcome.folder and (outcome.folder / "metrics.json").is_file():
            m = json.loads((outcome.folder / "metrics.json").read_text())
            ended = f", status {m.get('status')} at t = {m.get('sim_time_s', 0.0):.2f} s"
        outcome.problems.append(f"feasible, but exit {code} (duration {duration} s{ended})"
                                f"{': ' + lines[-1] if lines else ''}")
    if outcome.folder:
        _judge_flight(outcome, outcome.folder)
    elif code == cli.EXIT_OK:
        outcome.problems.append("exit 0 but no run folder printed")
    return outcome


def _judge_refusal(outcome: Outcome, path: Path) -> None:
    lines = [line for line in outcome.stderr.splitlines() if line.strip()]
    if outcome.exit_code != cli.EXIT_BAD_INPUT:
        outcome.problems.append(f"infeasible ({outcome.verdict.reason}), but exit {outcome.exit_code}, not 2")
    if len(lines) != 1:
        outcome.problems.append(f"infeasible: expected one line on stderr, found {len(lines)}: {lines[:3]}")
    elif path.name not in lines[0] and "mission" not in lines[0]:
        outcome.problems.append(f"infeasible: the line names neither the file nor a field: {lines[0]!r}")


def _judge_flight(outcome: Outcome, folder: Path) -> None:
    world, problems = outcome.world, outcome.problems
    metrics = json.loads((folder / "metrics.json").read_text())
    events = [json.loads(line) for line in (folder / "events.jsonl").read_text().splitlines()]
    trace = read_trace(folder)
    outcome.replan_p99_ms = metrics.get("replan_latency_p99_ms")
    outcome.sim_time = metrics.get("sim_time_s")
    outcome.replans_ms = [e["latency_ms"] for e in events if e["event"] == "replan" and "latency_ms" in e]
    z = np.column_stack([trace["z_x"], trace["z_y"], trace["z_z"]])
    r = np.column_stack([trace["r_x"], trace["r_y"], trace["r_z"]])
    if not len(z):
        problems.append("the trace is empty")
        return
    grid = world.grid
    z_cells = [tuple(c) for c in np.floor(z / CELL_SIZE).astype(int).tolist()]
    for name, cells in (("z", z_cells), ("r", [tuple(c) for c in np.floor(r / CELL_SIZE).astype(int).tolist()])):
        bad = next((i for i, c in enumerate(cells) if not grid.free(c)), None)
        if bad is not None:
            problems.append(f"collision: {name} in {list(cells[bad])} (not a free cell) at t = {trace['t'][bad]:.3f} s")

    flown, word, entered, visited = 0, [], [], []  # entered: (t, cell) of every cell z enters; visited: request cells
    for i in range(1, len(z_cells)):
        a, b = z_cells[i - 1], z_cells[i]
        if a != b:
            step = sum(abs(x - y) for x, y in zip(a, b, strict=True))
            if step != 1:
                problems.append(f"z jumped from {list(a)} to {list(b)} at t = {trace['t'][i]:.3f} s, not to a face "
                                "neighbour")
            flown += step
            entered.append((trace["t"][i], b))
            if b in grid.labels:
                word.append(grid.labels[b])
                visited.append(b)
    outcome.flown = flown
    outcome.clearance = clearance(world, r)

    visits = [e for e in events if e["event"] == "visit" and not e.get("start")]
    recorded = [label for e in visits for label in e["labels"]]
    # The planner may record holding in a request cell as visiting it again, and z may turn back on a request
    # cell's face, crossing it twice: compare the two records with repeats merged (the formulas of the families
    # do not tell a repeated letter from one; Spot checks each word as it is)
    recorded_cells = _merged([tuple(e["cell"]) for e in visits if e["labels"]])
    if recorded_cells != _merged(visited):
        problems.append(f"visit events at request cells {[list(c) for c in recorded_cells]}, but z entered "
                        f"{[list(c) for c in _merged(visited)]} (repeats merged)")
    completed = outcome.exit_code == cli.EXIT_OK  # what an unfinished flight read is not judged (it failed)
    for what, letters in (("the word z read", word), ("the recorded visits", recorded)):
        wrong = _word_problem(outcome, letters) if completed else None
        if wrong:
            problems.append(f"Spot, {what}: {wrong}")
    if metrics.get("mission_consistent") is not True:
        problems.append(f"metrics.json mission_consistent = {metrics.get('mission_consistent')}")
    # a finite flight satisfies a recurrence only through its lasso, which the planner may leave undecided
    satisfied = metrics.get("mission_satisfied")
    if completed and (satisfied is False or (satisfied is not True and outcome.verdict.stay_length < math.inf)):
        problems.append(f"metrics.json mission_satisfied = {satisfied}")

    served = metrics.get("local_requests_served") or []
    by_name = {r.name: r for r in world.local}
    order = [by_name[s["name"]] for s in served if s["name"] in by_name]
    if world.local and completed:
        expected = [r.name for r in world.priority_order]
        if [r.name for r in order] != expected:
            problems.append(f"local requests served {[s['name'] for s in served]}, expected all in priority order "
                            f"{expected}")
        if metrics.get("local_requests_in_priority_order") is not True:
            problems.append(f"metrics.json local_requests_in_priority_order = "
                            f"{metrics.get('local_requests_in_priority_order')}")
        for s in served:
            req = by_name.get(s["name"])
            if req is not None and not any(c == req.cell and t <= s["t"] + 1e-6 for t, c in entered):
                problems.append(f"local request {s['name']} served at {s['t']} s, but z had not entered "
                                f"{list(req.cell)} by then")

    bound = world.verdict(tuple(r.cell for r in order)).optimal if order else outcome.verdict.optimal
    outcome.optimal = bound
    if completed and flown < bound:
        problems.append(f"flew {flown} cells, less than the oracle's optimal {bound}: the oracle or the completion "
                        "rule is wrong")
    if flown > PATH_FACTOR * bound:
        problems.append(f"flew {flown} cells, more than {PATH_FACTOR:g} x the optimal {bound}")


def clearance(world: World, points: np.ndarray) -> float:
    """m: the least distance from the points (n, 3) to an obstacle box or to the grid's walls (0 inside one)."""
    walls = np.min(np.minimum(points, np.asarray(world.shape) * CELL_SIZE - points))
    if not world.boxes:
        return float(max(walls, 0.0))
    lo = np.array([box[0] for box in world.boxes], dtype=float) * CELL_SIZE
    hi = (np.array([box[1] for box in world.boxes], dtype=float) + 1.0) * CELL_SIZE
    nearest = np.inf
    for chunk in np.array_split(points, max(1, len(points) // 1000)):
        gap = np.maximum(np.maximum(lo[None] - chunk[:, None], chunk[:, None] - hi[None]), 0.0)
        nearest = min(nearest, float(np.sqrt((gap**2).sum(-1)).min()))
    return float(max(min(nearest, walls), 0.0))


def _merged(cells: list) -> list:
    """The sequence without consecutive repeats."""
    return [c for i, c in enumerate(cells) if i == 0 or c != cells[i - 1]]


def _word_problem(outcome: Outcome, word: list[str]) -> str | None:
    """What Spot finds wrong with a flight's word, or None: it must satisfy the formula followed by holding for
    ever, when the mission can complete by holding; else as a lasso closed at its first accepting visit, after
    at least cycles + 1 accepting visits."""
    world = outcome.world
    if outcome.verdict.stay_length < math.inf:
        return None if satisfies(world.formula, word) else f"{word}, then holding, does not satisfy {world.formula!r}"
    cycles = world.cycles or 1
    visits, first = accepting_visits(world.formula, world.grid.labels.values(), word)
    if first is None or visits < cycles + 1:
        return f"{word} makes {visits} accepting visits closing a cycle, expected the prefix and {cycles} cycles"
    if not satisfies(world.formula, word[:first + 1], word[first + 1:]):
        return f"the lasso {word[:first + 1]} ({word[first + 1:]})^w does not satisfy {world.formula!r}"
    return None


def trace_fingerprint(folder: Path) -> dict[str, list[float]]:
    """Per trace column: its length, sum, sum of |x|, first and last value. Two runs whose traces agree to the
    last bits have fingerprints within `FINGERPRINT_RTOL` of each other: a platform's libm or numpy SIMD
    kernels may round a transcendental function's last bit differently (a sha256 of the numbers then differs
    between CPUs), while any change of behaviour moves these sums far more."""
    trace = read_trace(folder)
    out = {}
    for name, column in trace.items():
        x = np.asarray(column, dtype=np.float64)
        out[name] = [float(len(x)), math.fsum(x), math.fsum(np.abs(x)), float(x[0]), float(x[-1])] if len(x) else []
    return out


FINGERPRINT_RTOL = 1e-9  # relative; with an absolute floor of the same size for sums near zero


def same_fingerprint(found: dict[str, list[float]], expected: dict[str, list[float]]) -> bool:
    """Whether two trace fingerprints agree (same columns, every figure within FINGERPRINT_RTOL)."""
    def close(a: list[float], b: list[float]) -> bool:
        return len(a) == len(b) and all(
            math.isclose(x, y, rel_tol=FINGERPRINT_RTOL, abs_tol=FINGERPRINT_RTOL) or (math.isnan(x) and math.isnan(y))
            for x, y in zip(a, b, strict=True))

    return found.keys() == expected.keys() and all(close(found[k], expected[k]) for k in expected)


def trace_sha256(folder: Path) -> str:
    """The sha256 of a run's trace as the text trace.csv was before the trace became Parquet (csv.writer's rows
    of repr(float) of every column): the numbers only, not the file's metadata (a run's name), and the digest
    the recorded references hold."""
    trace = read_trace(folder)
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(trace)
    writer.writerows([repr(float(x)) for x in row] for row in zip(*trace.values(), strict=True))
    return hashlib.sha256(out.getvalue().encode()).hexdigest()
