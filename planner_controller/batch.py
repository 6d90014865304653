"""Many lockstep runs over worker processes: the machinery of the `experiments` command.

A `Job` is one run (a scenario file flown at a speed with a controller, on an FMU). Worker processes (`serve`)
fly jobs against plant processes of their own, one per FMU, reused across their runs (`WorkerPlants`). A
`Study` is a group of jobs that asks for them in batches (all at once, or one after another as in a sweep
that stops at its first unsafe speed, `until_unsafe`); the `Scheduler` feeds the studies' jobs to the
workers, flies each distinct run once, and draws the progress bar.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import multiprocessing
import queue
import signal
import time
from collections.abc import Generator, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

from planner_controller import runtime
from planner_controller.controller import ExitStatus
from planner_controller.scenario import ControllerSpec, Scenario, load
from protocol.auth import new_key

LOCKSTEP = "lockstep"
RESULT_TIMEOUT_S = 0.5  # s between checks on the workers while waiting for a result


class ExperimentError(RuntimeError):
    """The experiments could not run; the message is one line."""


class ExperimentInputError(ExperimentError, ValueError):
    """A bad argument: an output folder that is not empty, a worker count below 1."""


class WorkerDied(ExperimentError):
    """A worker process ended without being asked to."""


# ---- one run ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Job:
    """One run: a scenario file flown at a speed with a controller, on an FMU."""

    scenario: Path  # the scenario file
    name: str  # the run's name: its folder is <out>/<name>-<UTC stamp>
    out: Path  # the folder its run folder goes in
    fmu: Path  # the plant FMU
    v_max: float  # m/s, speed bound of Sigma_k
    controller: ControllerSpec
    duration: float  # s, simulated time limit
    figures: bool  # write the run's own PNGs
    cost: float  # s, expected simulated time (the scheduler starts long runs first)

    @property
    def key(self) -> tuple:
        """What makes two jobs the same run (lockstep runs are deterministic, so one is flown once)."""
        return (self.scenario, self.fmu, self.v_max, self.controller, self.duration)


@dataclass(frozen=True)
class Outcome:
    """How a job ended, as far as the scheduler needs it; the report reads the numbers from the folder."""

    job: Job
    folder: Path | None  # None when the run could not start
    status: str  # an ExitStatus value, or "error"
    fault: str | None  # one line, when the plant failed
    error: str | None  # one line, when the run raised
    completed: bool
    left_assigned_cells: bool | None

    @property
    def safe(self) -> bool:
        """Completed without the vehicle ever leaving its assigned cells."""
        return self.completed and self.left_assigned_cells is False


def scenario_for(job: Job) -> Scenario:
    """The job's scenario: the file with the job's name, speed, controller and time limit.

    The overrides are appended to the scenario text as TOML comments, so the run folder's scenario.toml says
    what was flown.
    """
    base = load(job.scenario)
    controller = {k: v for k, v in dataclasses.asdict(job.controller).items() if k != "gains_file"}
    overrides = {"name": job.name, "vehicle.v_max": job.v_max,
                 "vehicle.v_slow": min(base.vehicle.v_slow, job.v_max), "run.duration": job.duration,
                 "controller": controller}
    note = "\n# experiments: this run overrides the file above with\n" + "".join(
        f"#   {key} = {json.dumps(value)}\n" for key, value in overrides.items())
    return dataclasses.replace(
        base, name=job.name, text=base.text + note,
        vehicle=dataclasses.replace(base.vehicle, v_max=job.v_max, v_slow=overrides["vehicle.v_slow"]),
        controller=job.controller, run=dataclasses.replace(base.run, duration=job.duration, mode=LOCKSTEP))


class WorkerPlants:
    """A worker's plant processes, one per FMU, each reused across the worker's runs.

    A plant exits by itself after `IDLE_TIMEOUT_S` without a message (so none outlives a worker that died);
    one that has been idle for half of that, or has exited, is replaced before its next run, so a run never
    meets a plant on its way out. A worker flies both FMUs, so one of its plants can idle for minutes.
    """

    IDLE_TIMEOUT_S = 60.0  # s

    def __init__(self) -> None:
        self._plants: dict[Path, tuple[runtime.PlantProcess, tuple[str, int]]] = {}
        self._used: dict[Path, float] = {}  # s, monotonic time each plant last finished a run

    def address(self, fmu: Path) -> tuple[str, int]:
        """The address of a live plant for `fmu`, started (or replaced) if needed."""
        entry = self._plants.get(fmu)
        stale = time.monotonic() - self._used.get(fmu, 0.0) > self.IDLE_TIMEOUT_S / 2
        if entry is not None and (stale or entry[0].proc is None or entry[0].proc.poll() is not None):
            self.discard(fmu)
            entry = None
        if entry is None:
            process = runtime.PlantProcess(fmu, LOCKSTEP, idle_timeout=self.IDLE_TIMEOUT_S, key=new_key())
            entry = self._plants[fmu] = (process, process.start())
        return entry[1]

    def key(self, fmu: Path) -> bytes | None:
        """The link key of the plant for `fmu` (after `address`)."""
        return self._plants[fmu][0].key

    def used(self, fmu: Path) -> None:
        """Note that the plant of `fmu` just finished a run."""
        self._used[fmu] = time.monotonic()

    def discard(self, fmu: Path) -> None:
        """Stop the plant of `fmu` (after a fault, or before replacing it)."""
        entry = self._plants.pop(fmu, None)
        if entry is not None:
            entry[0].stop()

    def close(self) -> None:
        for fmu in list(self._plants):
            self.discard(fmu)


def run_job(job: Job, plants: WorkerPlants) -> Outcome:
    """Fly one job against this worker's plant for its FMU."""
    try:
        scenario = scenario_for(job)
        address = plants.address(job.fmu)
        result = runtime.run_route(scenario, job.out, mode=LOCKSTEP, plant=address, figures=job.figures,
                                   key=plants.key(job.fmu))
    except Exception as exc:  # one broken run must not end a batch of hundreds: the report shows its message
        return Outcome(job, None, "error", None, f"{type(exc).__name__}: {exc}".splitlines()[0], False, None)
    if result.status in (ExitStatus.PLANT_LOST, ExitStatus.PLANT_ERROR):
        plants.discard(job.fmu)
    else:
        plants.used(job.fmu)
    m = result.metrics
    return Outcome(job, result.folder, result.status.value, result.fault, None, bool(m["completed"]),
                   m.get("left_assigned_cells"))


def serve(tasks: multiprocessing.Queue, results: multiprocessing.Queue) -> None:
    """A worker process: run jobs until the None sentinel, then stop its plant processes.

    SIGINT is ignored here (and so by the plants it starts): the main process stops the workers in order.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    plants = WorkerPlants()
    try:
        while (job := tasks.get()) is not None:
            results.put(run_job(job, plants))
    finally:
        plants.close()


class WorkerPool:
    """`workers` processes running jobs (`serve`); a context manager that stops them on exit."""

    def __init__(self, workers: int):
        if workers < 1:
            raise ExperimentInputError(f"--workers: expected an integer >= 1, found {workers}")
        context = multiprocessing.get_context("spawn")  # no fork of a process that may hold threads
        self._tasks = context.Queue()
        self._results = context.Queue()
        self._procs = [context.Process(target=serve, args=(self._tasks, self._results),
                                       name=f"experiments-{i}") for i in range(workers)]
        for proc in self._procs:
            proc.start()

    def submit(self, job: Job) -> None:
        """Hand a job to the next free worker."""
        self._tasks.put(job)

    def result(self, timeout: float) -> Outcome | None:
        """The next finished job, or None after `timeout` s; raises ExperimentError if a worker died."""
        try:
            return self._results.get(timeout=timeout)
        except queue.Empty:
            dead = [p for p in self._procs if not p.is_alive()]
            if dead:
                proc = dead[0]
                raise WorkerDied(f"worker process {proc.name} died (exit code {proc.exitcode})") from None
            return None

    def close(self) -> None:
        for _ in self._procs:
            self._tasks.put(None)
        for proc in self._procs:
            proc.join(runtime.PLANT_STOP_TIMEOUT_S * 2)
            if proc.is_alive():
                proc.terminate()
                proc.join()

    def __enter__(self) -> WorkerPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---- progress ---------------------------------------------------------------------------------------------


class Progress:
    """A progress bar on a stream (stderr): redrawn in place on a terminal, one line per 10 % otherwise."""

    WIDTH = 28  # characters of the bar

    def __init__(self, stream: TextIO):
        self.stream = stream
        self.started = time.monotonic()
        self.tty = stream.isatty()
        self._last_tenth = -1
        self._width = 0

    def elapsed(self) -> float:
        return time.monotonic() - self.started

    def show(self, done: int, total: int, note: str) -> None:
        """Draw the bar: `done` of `total` runs, the elapsed time, and a note (the last run's name)."""
        fraction = done / total if total else 1.0
        filled = int(round(self.WIDTH * fraction))
        minutes, seconds = divmod(int(self.elapsed()), 60)
        bar = "#" * filled + "." * (self.WIDTH - filled)
        line = f"[{bar}] {done}/{total} runs {minutes}:{seconds:02d}  {note}"
        if self.tty:
            self.stream.write("\r" + line.ljust(self._width))
            self._width = len(line)
        elif int(fraction * 10) != self._last_tenth:
            self._last_tenth = int(fraction * 10)
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty and self._width:
            self.stream.write("\n")
            self.stream.flush()


# ---- studies and the scheduler ----------------------------------------------------------------------------

Steps = Generator[list[Job], list[Outcome], list[Outcome]]


def all_at_once(jobs: Iterable[Job]) -> Steps:
    """Ask for every job at once; return their outcomes."""
    return (yield list(jobs))


def until_unsafe(jobs: Iterable[Job]) -> Steps:
    """A sweep in ascending speed that stops at its first unsafe run (it decides the highest safe speed)."""
    outcomes: list[Outcome] = []
    for job in jobs:
        (outcome,) = yield [job]
        outcomes.append(outcome)
        if not outcome.safe:
            break
    return outcomes


@dataclass
class Study:
    """A named group of runs: `steps` asks for batches of jobs and gets their outcomes back."""

    name: str
    steps: Steps
    planned: int  # the most runs it may ask for (the progress bar's total)
    sequential: bool  # its runs wait on each other: the scheduler gives them precedence
    asked: int = 0
    batch: list[Job] = field(default_factory=list)
    outcomes: list[Outcome] | None = None  # set when it has finished

    def advance(self, sent: list[Outcome] | None) -> None:
        """Give the study the outcomes of its last batch (None to start it); take its next batch."""
        try:
            self.batch = self.steps.send(sent)
        except StopIteration as stop:
            self.batch, self.outcomes = [], stop.value
        self.asked += len(self.batch)

    @property
    def finished(self) -> bool:
        return self.outcomes is not None


class Scheduler:
    """Feeds the studies' jobs to the workers: sequential sweeps first, then the longest runs; each once."""

    def __init__(self, pool: WorkerPool, workers: int, progress: Progress):
        self.pool = pool
        self.workers = workers
        self.progress = progress
        self.studies: list[Study] = []
        self.outcomes: dict[tuple, Outcome] = {}
        self._queue: list[tuple[int, float, int, Job]] = []
        self._known: set[tuple] = set()
        self._in_flight = 0
        self._ran = 0

    def add(self, study: Study) -> None:
        study.advance(None)
        self.studies.append(study)
        self._settle()

    def _settle(self) -> None:
        """Queue the jobs the studies ask for; hand back every batch whose runs are all done."""
        moved = True
        while moved:
            moved = False
            for study in self.studies:
                if study.finished:
                    continue
                for job in study.batch:
                    if job.key not in self._known:
                        self._known.add(job.key)
                        rank = (0 if study.sequential else 1, -job.cost, len(self._known))
                        heapq.heappush(self._queue, (*rank, job))
                if all(job.key in self.outcomes for job in study.batch):
                    study.advance([self.outcomes[job.key] for job in study.batch])
                    moved = True

    @property
    def total(self) -> int:
        """Runs done, running, queued, and still possible (a sweep that stops early lowers it)."""
        later = sum(s.planned - s.asked for s in self.studies if not s.finished)
        return self._ran + self._in_flight + len(self._queue) + max(later, 0)

    def step(self, note: str = "") -> bool:
        """Start what the workers can take, wait (briefly) for one result; False when nothing is running."""
        while self._in_flight < self.workers and self._queue:
            self.pool.submit(heapq.heappop(self._queue)[-1])
            self._in_flight += 1
        if not self._in_flight:
            return False
        outcome = self.pool.result(RESULT_TIMEOUT_S)
        if outcome is not None:
            self._in_flight -= 1
            self._ran += 1
            self.outcomes[outcome.job.key] = outcome
            self._settle()
            note = note or outcome.job.name
        self.show(note)
        return True

    def show(self, note: str) -> None:
        self.progress.show(self._ran, self.total, note)
