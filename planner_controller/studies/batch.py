"""Many lockstep runs on the engine (engine.py, Dask): the jobs and studies of the `experiments` command.

A `Job` is one run (a scenario file flown at a speed with a controller, on an FMU, over a link); `run_job`
flies it on a worker (engine.fly: in the worker's process, or against the worker's plant process of its FMU).
A `Study` is a group of jobs that asks for them in batches (all at once, or one after another as in a sweep
that stops at its first unsafe speed, `until_unsafe`). The
`Runner` hands the studies' jobs to the engine, flies each distinct run once (sequential sweeps first,
since their next run waits on the last one, then the longest runs), and moves the progress bar, whose total
is fixed when the runs start (`Tally`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Generator, Iterable
from dataclasses import dataclass, field
from functools import cache, cached_property
from pathlib import Path
from typing import TextIO

from distributed import Future, wait
from tqdm import tqdm

from planner_controller.scenario import ControllerSpec, Scenario, ScenarioError, load
from planner_controller.studies import bars
from planner_controller.studies.engine import BATCH_LINK, LOCKSTEP, Engine, fly

RESULT_TIMEOUT_S = 0.5  # s between checks on the tuning while waiting for a result
SEQUENTIAL_PRIORITY = 1e9  # added to a sequential study's runs' priority (the others': their cost in s)


class ExperimentError(RuntimeError):
    """The experiments could not run; the message is one line."""


class ExperimentInputError(ExperimentError, ValueError):
    """A bad argument: an output folder that is not empty, a worker count below 1."""


class WorkerDied(ExperimentError):
    """A run could not be flown on any worker (the workers it was given to died)."""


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
    link: str = BATCH_LINK  # engine.LINKS: how the run reaches its plant (not in `key`: both fly the same run)

    @property
    def key(self) -> tuple:
        """What makes two jobs the same run (lockstep runs are deterministic, so one is flown once): what the
        scenario file says, not where it is (`scenario_identity`), and the job's FMU, speed, controller and time
        limit. E7's ideal, windless comparison files say what scenarios/routes/comparison.toml says, so its
        sweeps at E1's alpha and u_max fly E1's runs."""
        return (self.identity, self.fmu, self.v_max, self.controller, self.duration)

    @cached_property
    def identity(self) -> str:
        """`scenario_identity` of the job's file as it is when first asked (once per job)."""
        try:
            stat = self.scenario.stat()
        except OSError:
            return f"file {self.scenario}"  # its run will say why it cannot fly
        return scenario_identity(self.scenario, stat.st_mtime_ns, stat.st_size)


@cache
def scenario_identity(path: Path, mtime_ns: int, size: int) -> str:
    """A digest of the scenario a file loads to, without its name, its path or its text (the run's name and
    the file's comments do not change the flight; a relative path in it is resolved by the reader), read once
    per file version (`mtime_ns`, `size`). A file that does not load is known by its path (its run will say
    why it cannot fly)."""
    try:
        s = load(path)
    except ScenarioError:
        return f"file {path}"
    body = repr(dataclasses.replace(s, name="", path=Path(), text="", source=None))
    return hashlib.sha256(body.encode()).hexdigest()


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
    overrides = {"name": job.name, "vehicle.v_max": job.v_max,
                 "vehicle.v_slow": min(base.vehicle.v_slow, job.v_max), "run.duration": job.duration,
                 "controller": job.controller.table()}
    note = "\n# experiments: this run overrides the file above with\n" + "".join(
        f"#   {key} = {json.dumps(value)}\n" for key, value in overrides.items())
    return dataclasses.replace(
        base, name=job.name, text=base.text + note,
        vehicle=dataclasses.replace(base.vehicle, v_max=job.v_max, v_slow=overrides["vehicle.v_slow"]),
        controller=job.controller, run=dataclasses.replace(base.run, duration=job.duration, mode=LOCKSTEP))


def run_job(job: Job) -> Outcome:
    """The engine's task: fly one job on the worker it runs on, over the job's link."""
    try:
        result = fly(scenario_for(job), job.out, job.fmu, job.figures, job.link)
    except Exception as exc:  # one broken run must not end a batch of hundreds: the report shows its message
        return Outcome(job, None, "error", None, f"{type(exc).__name__}: {exc}".splitlines()[0], False, None)
    m = result.metrics
    return Outcome(job, result.folder, result.status.value, result.fault, None, bool(m["completed"]),
                   m.get("left_assigned_cells"))


# ---- studies and the runner --------------------------------------------------------------------------------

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
    sequential: bool  # its runs wait on each other: the runner gives them precedence
    possible: tuple[Job, ...]  # every job it may ask for (the progress bar's total counts a shared run once)
    batch: list[Job] = field(default_factory=list)
    outcomes: list[Outcome] | None = None  # set when it has finished

    def advance(self, sent: list[Outcome] | None) -> None:
        """Give the study the outcomes of its last batch (None to start it); take its next batch."""
        try:
            self.batch = self.steps.send(sent)
        except StopIteration as stop:
            self.batch, self.outcomes = [], stop.value

    @property
    def finished(self) -> bool:
        return self.outcomes is not None


class Tally:
    """The progress bar's count of runs, with a total that does not move while the runs go on.

    The total is every distinct run the studies may ask for, plus runs `reserve`d for studies that are not known
    yet (E6's tuned sweeps, known when the tuning ends). A run counts as done when it was flown, or when no
    unfinished study can ask for it any more (a sweep that stopped at its first unsafe speed); a reserve that was
    not used counts as done once `settle` says no more studies will come.
    """

    def __init__(self, desc: str, stream: TextIO | None = None):
        self.desc = desc
        self.stream = stream
        self.bar: tqdm | None = None  # drawn from `start` on, once the total is known
        self.studies: list[Study] = []
        self.keys: set[tuple] = set()
        self.flown: set[tuple] = set()
        self.reserved = 0
        self.settled = False

    def start(self) -> tqdm:
        """Draw the bar, with the runs expected so far as its total."""
        self.bar = bars.bar(self.total, "run", self.desc, self.stream, initial=self.done)
        return self.bar

    def reserve(self, runs: int) -> None:
        self.reserved += runs
        self._draw()

    def expect(self, study: Study) -> None:
        """Count a study's runs in the total (drawing them from the reserve, if any is left)."""
        new = len({job.key for job in study.possible} - self.keys)
        self.keys |= {job.key for job in study.possible}
        self.studies.append(study)
        self.reserved = max(0, self.reserved - new)
        self._draw()

    def settle(self) -> None:
        self.settled = True
        self._draw()

    def flew(self, key: tuple, note: str) -> None:
        self.flown.add(key)
        self._draw(note)

    @property
    def total(self) -> int:
        return len(self.keys) + self.reserved

    @property
    def done(self) -> int:
        open_keys = {job.key for s in self.studies if not s.finished for job in s.possible}
        dropped = len(self.keys - self.flown - open_keys)
        return len(self.flown & self.keys) + dropped + (self.reserved if self.settled else 0)

    def close(self) -> None:
        """The last state: the runs flown and those no study needed after all (or reserved and not used)."""
        if self.bar is not None:
            self.bar.set_postfix_str(f"{len(self.flown)} flown, {self.done - len(self.flown)} not needed",
                                     refresh=False)
            self._draw()
            self.bar.close()

    def _draw(self, note: str | None = None) -> None:
        if self.bar is None:
            return
        self.bar.total = self.total
        self.bar.n = self.done
        if note is not None:
            self.bar.set_postfix_str(note, refresh=False)
        self.bar.refresh()


def task_key(job: Job) -> str:
    """The engine's name for a job's task: the same run into the same folder is one task."""
    return "run-" + hashlib.sha256(repr((job.key, str(job.out))).encode()).hexdigest()[:24]


class Runner:
    """Hands the studies' jobs to the engine: each distinct run once, sequential sweeps first, then the
    longest runs (Dask priorities); gives each study its outcomes as they come back."""

    def __init__(self, engine: Engine, tally: Tally):
        self.engine = engine
        self.tally = tally
        self.studies: list[Study] = []
        self.outcomes: dict[tuple, Outcome] = {}
        self.running: dict[Future, Job] = {}
        self._known: set[tuple] = set()
        self._waited_on: set[tuple] = set()  # runs a sequential study may ask for: flown with its precedence

    def add(self, study: Study) -> None:
        """Start a study (its runs are counted in the tally by whoever made it: `Tally.expect`)."""
        self.add_all([study])

    def add_all(self, studies: Iterable[Study]) -> None:
        """Start studies together: a run that one of them asks for at once and a sequential one may ask for
        later (E1's, which E6's and E7's sweeps share) is given the sequential precedence when it is submitted
        (a task's priority cannot change once it is), so no sweep waits at the end on a run left for last."""
        studies = list(studies)
        self._waited_on |= {job.key for s in studies if s.sequential for job in s.possible}
        for study in studies:
            study.advance(None)
            self.studies.append(study)
        self._settle()

    def _settle(self) -> None:
        """Submit the jobs the studies ask for; hand back every batch whose runs are all done."""
        moved = True
        while moved:
            moved = False
            for study in self.studies:
                if study.finished:
                    continue
                for job in study.batch:
                    if job.key not in self._known:
                        self._known.add(job.key)
                        waited_on = study.sequential or job.key in self._waited_on
                        priority = job.cost + (SEQUENTIAL_PRIORITY if waited_on else 0.0)
                        future = self.engine.submit(run_job, job, key=task_key(job), priority=priority)
                        self.running[future] = job
                if all(job.key in self.outcomes for job in study.batch):  # each study sees its own jobs
                    study.advance([dataclasses.replace(self.outcomes[job.key], job=job) for job in study.batch])
                    moved = True

    def step(self, timeout: float | None = None) -> bool:
        """Wait (at most `timeout` s, None: until one ends) for runs; False when nothing is running."""
        if not self.running:
            return False
        try:
            done = wait(list(self.running), timeout=timeout, return_when="FIRST_COMPLETED").done
        except TimeoutError:
            self.tally.bar.refresh()  # the elapsed time and the ETA go on
            return True
        for future in done:
            job = self.running.pop(future)
            try:
                outcome = future.result()
            except Exception as exc:  # the engine gave up on it: the workers it went to died
                raise WorkerDied(f"run {job.name} was lost: {type(exc).__name__}: {exc}".splitlines()[0]) from None
            self.outcomes[job.key] = outcome
            self._settle()
            self.tally.flew(job.key, job.name)
        return True
