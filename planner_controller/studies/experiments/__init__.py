"""The thesis's chapter-6 experiments, and what goes beyond them, in one command (`experiments`).

- E1 (section 6.2, figures 16-34): the highest safe v_max on the comparison route, ASR and PD.
- E2 (figures 40-42): the tracking error against the bound 2 v_max / k on the ten Appendix-A routes.
- E3 (figures 35-36): the narrow passage at 0.8 m/s, ASR and PD.
- E4 (figures 37-39): the surveillance mission: verification, trajectory, error, steady error after turns.
- E5 (figure 43): the fine-resolution area: trajectory and mode switches.
- E6 (beyond the thesis): the highest safe v_max against the interface's time scale k on the quadrotor, with
  the defaults and with the gains of the tuning command; the bound as a theorem on the double-integrator FMU.
- E7 (beyond the thesis): the conditions map, where the thesis's ordering of ASR and PD holds.

Each experiment is a module of this package (e1.py ... e7.py): its studies (the runs it needs), its
`collect` (typed records, records.py), its report section and its figures; results.py registers them and
writes results.json and report.md from the records. This module runs them.

Every run is a lockstep run with its own run folder under one experiments folder. The runs are spread over
worker processes, each of which steps the FMU in its own process (`--link inproc`, the default: each worker
loads an FMU once and resets it for each run) or keeps one plant process per FMU and reuses it for all its
runs (`--link udp`); both links fly the same runs. The schedule (`--schedule`):

- "pooled" (the default): the runs of every experiment go into one pool at once, E7's with E1-E6's, so the
  workers never wait at a barrier between experiments: while E6 waits on the tuning or a sweep on its last
  run, the others' runs fly. The runner flies a run that two experiments ask for once, whatever the files'
  names (batch.Job.key: E7's E4 at alpha = 0.185 is E4's own run, and its ideal, windless sweeps at E1's alpha
  and u_max fly E1's runs), the sequential sweeps' runs first, then the longest. Once a phase's runs are done
  (E1-E6, then E7), its experiments' `collect` reads their numbers back from the run folders into their
  records in this process, and each experiment's `draw` becomes a task on the workers, below every run in
  priority (the costlier first), so the figures fill the last run's tail and are drawn two at a time;
  results.py writes results.json and report.md once every figure is in. No thread runs in this process
  when the workers are forked (the tuning's starts after), and the figures are drawn in the workers, not
  beside them.
- "phased", the scheduling before, kept to measure against (`python -m bench.experiments`): E7's runs only
  after E1-E6's, and the figures drawn by this process at the end.

The runs that show a figure of the thesis (E1's figure speeds, E3-E5) write their own PNGs only with
`--run-figures`: the report draws those figures from the same traces. The jobs and studies are in batch.py,
the engine (Dask) in engine.py.

"Safe" (E1, E6) means the run completed (reached its goal) and the vehicle never left the assigned cells;
the highest safe v_max of a sweep is the highest grid speed at which the run, and the run at every lower grid
speed, was safe (`report.max_safe_speed`).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import sys
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, TextIO

from distributed import Future

from planner_controller.exits import EXIT_BAD_INPUT, EXIT_FAULT, EXIT_INCOMPLETE, EXIT_INTERRUPTED, EXIT_OK
from planner_controller.flight.runlog import new_run_dir
from planner_controller.scenario import REPO_ROOT
from planner_controller.studies.batch import (
    RESULT_TIMEOUT_S,
    ExperimentInputError,
    Job,
    Outcome,
    Runner,
    Study,
    Tally,
    WorkerDied,
    all_at_once,
    until_unsafe,
)
from planner_controller.studies.engine import BATCH_LINK, LINKS, Engine, EngineInputError
from planner_controller.studies.experiments import e1, e4, e6, e7, records
from planner_controller.studies.experiments.plan import COMPARISON, FULL, QUICK, Collected, ExperimentConfig, Plan
from planner_controller.studies.experiments.results import EXPERIMENTS, Results, ran, write
from planner_controller.studies.experiments.tuning import TUNED_KINDS, Tuned, given_gains, tune, tuning_available
from planner_controller.studies.report import FAILURE_KEYS, relative, speed
from plant_fmu import build

__all__ = ["COMPARISON", "FULL", "QUICK", "ExperimentConfig", "ExperimentInputError", "ExperimentResult", "Job",
           "Outcome", "Study", "Tally", "WorkerDied", "all_at_once", "main", "run_experiments", "summary",
           "until_unsafe"]


def experiment_folder(out: Path | None) -> Path:
    """runs/experiments-<UTC stamp>/, or `out` (which must be empty or not exist yet)."""
    if out is None:
        return new_run_dir(REPO_ROOT / "runs", "experiments")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ExperimentInputError(f"{out}: --out: expected an empty or new folder, found a non-empty one")
    out.mkdir(parents=True, exist_ok=True)
    return out


@dataclass(frozen=True)
class ExperimentResult:
    """What `run_experiments` made."""

    folder: Path  # the experiments folder
    report: Path  # its report.md
    records: Results  # what results.json holds, typed
    wall_time_s: float
    errors: int  # runs that raised, or ended by a fault of the plant

    @property
    def results(self) -> dict[str, Any]:
        """results.json's data."""
        return self.records.to_json()


SHOWN_NAMES, SHOWN_CHARS = 3, 20  # of the names --only gets wrong, how many its error shows, and how much of each


def select(only: str | Iterable[str] | None) -> tuple[frozenset[str] | None, dict[str, tuple[str, ...]]]:
    """The experiments that `--only` names (comma-separated, in any case) with those whose records theirs are
    built from (each module's NEEDS: E6's reads E1's), and what was added for which: {added: (by, ...)}; None,
    every experiment, for None. ExperimentInputError for a name that is no experiment's, or none at all."""
    if only is None:
        return None, {}
    modules = {m.NAME: m for m in EXPERIMENTS}
    given = [str(name).strip() for name in (only.split(",") if isinstance(only, str) else only) if str(name).strip()]
    unknown = list(dict.fromkeys(name for name in given if name.upper() not in modules))  # each once, in order
    if unknown or not given:  # at most SHOWN_NAMES of them, each cut to SHOWN_CHARS: the message stays one short line
        shown = [text if len(text := repr(name)) <= SHOWN_CHARS else text[:SHOWN_CHARS] + "..." for name in unknown]
        more = len(shown) - SHOWN_NAMES
        found = (", ".join(shown[:SHOWN_NAMES]) + (f" and {more} more" if more > 0 else "")) if unknown else "none"
        raise ExperimentInputError(f"--only: expected experiment names among {', '.join(modules)}, separated by "
                                   f"commas, found {found}")
    asked = {name.upper() for name in given}
    chosen, added = set(asked), dict[str, list[str]]()
    wanted = sorted(asked)  # each name goes in once: when asked for, or when first needed
    while wanted:
        name = wanted.pop()
        for need in getattr(modules[name], "NEEDS", ()):
            if need not in asked:
                added.setdefault(need, []).append(name)
            if need not in chosen:
                chosen.add(need)
                wanted.append(need)
    return frozenset(chosen), {need: tuple(by) for need, by in added.items()}


def modules_of(plan: Plan) -> tuple[ModuleType, ...]:
    """The experiment modules the plan flies, in the registry's order."""
    return tuple(m for m in EXPERIMENTS if plan.experiments is None or m.NAME in plan.experiments)


def phase_studies(plan: Plan, phase: int) -> dict[str, Study]:
    """Every study of the plan's experiments of a phase."""
    return {name: study for m in modules_of(plan) if phase == m.PHASE for name, study in m.studies(plan).items()}


SCHEDULES = ("pooled", "phased")  # how the runs are handed to the workers (run_experiments)
SCHEDULE = "pooled"
DRAW_PRIORITY = -1.0  # the figure tasks' Dask priority: below every run's (a run's is its cost, >= 0), and the
# costlier first among them (an experiment module's DRAW_COST_S, CPU seconds of its figures, default 1 s)


def run_experiments(out: Path | None = None, config: ExperimentConfig = FULL, workers: int = 2,
                    gains: Mapping[str, Path] | None = None, stream: TextIO = sys.stderr,
                    link: str = BATCH_LINK, schedule: str = SCHEDULE, run_figures: bool = False,
                    only: str | Iterable[str] | None = None) -> ExperimentResult:
    """Run the experiments and write the report; `only` (`select`): these experiments alone, with those they
    need, the report and results.json without the others; `gains` (kind -> gains file) replaces the tuning command;
    `link` (engine.LINKS): how the runs reach their plants; `schedule` (SCHEDULES): "pooled", every
    experiment's runs in one pool with the figures drawn by the workers, or "phased", E7 after E1-E6 and the
    figures drawn here at the end (the scheduling before, kept to measure against: bench/experiments.py);
    `run_figures`: the runs that show a thesis figure (E1's figure speeds, E3-E5) write their own PNGs too
    (off by default: the report draws those figures from the same traces)."""
    if link not in LINKS:
        raise ExperimentInputError(f"--link: expected one of {', '.join(LINKS)}, found {link!r}")
    if schedule not in SCHEDULES:
        raise ExperimentInputError(f"--schedule: expected one of {', '.join(SCHEDULES)}, found {schedule!r}")
    experiments, added = select(only)  # before the folder: a bad name leaves nothing behind
    if added:
        print("experiments: also " + "; ".join(f"{need}, which {' and '.join(by)} needs" for need, by in added.items()),
              file=stream, flush=True)
    folder = experiment_folder(out)
    started = time.monotonic()
    fmus = {name: build.build(name) for name in build.MODELS}
    batch = Batch(Plan(folder, config, fmus, link, run_figures, experiments), workers, gains, started)
    try:
        with Engine(workers) as engine:  # before the bar: a bad --workers is one line and nothing else
            batch.start_tuning()  # once the workers are forked: no thread runs beside a fork
            phases = sorted(batch.studies)
            for group in [phases] if schedule == "pooled" else [[phase] for phase in phases]:
                batch.fly(engine, group, stream, draw_on_workers=schedule == "pooled")
            figures = batch.figures() if schedule == "pooled" else None
    except EngineInputError as exc:
        raise ExperimentInputError(str(exc)) from None
    finally:
        batch.stop_tuning()
    results = batch.results()
    results = dataclasses.replace(results, figures=draw(folder, results) if figures is None else figures)
    report_path = write(folder, results)
    return ExperimentResult(folder, report_path, results, time.monotonic() - started, len(results.errors))


class Batch:
    """The experiments' runs on one engine: their studies by phase, E6's tuning, the records of each phase
    once its runs are done, and (pooled) the workers' tasks drawing each experiment's figures.

    Groups of phases are flown one after another (`fly`): all phases in one group is the pooled schedule,
    where E7's runs fill the workers while E1-E6 wait on the tuning or on a sweep's last run; one group per
    phase is the phased one. Whatever the grouping, a phase is collected once its runs are done and the
    phases before it are collected (E7's record sees E1-E6's), and a run two experiments ask for is flown
    once per group (batch.Runner).
    """

    def __init__(self, plan: Plan, workers: int, gains: Mapping[str, Path] | None, started: float):
        self.plan, self.workers, self.started = plan, workers, started
        self.studies = {phase: phase_studies(plan, phase) for phase in sorted({m.PHASE for m in EXPERIMENTS})}
        self.tuned: dict[str, Tuned] = given_gains(gains) if gains is not None else {}
        self.tuning_note = None
        if gains is None and not plan.config.tune:
            self.tuning_note = "not run with --quick (the full run tunes the gains with the tuning command)"
        elif gains is None and not tuning_available():
            self.tuning_note = "the tuning command (planner_controller/studies/tune.py) is not in this checkout"
        flies_e6 = e6 in modules_of(plan)
        self.tuning = gains is None and self.tuning_note is None and flies_e6
        # E6's tuned sweeps by controller kind: known now (given gains), or once the kind's tuning ends
        self.tuned_sweeps = {kind: e6.tuned_studies(plan, {kind: t}) for kind, t in self.tuned.items() if flies_e6}
        self.executor: concurrent.futures.ThreadPoolExecutor | None = None
        self.pending: dict[str, concurrent.futures.Future] = {}
        self.done: dict[str, Any] = {}  # experiment name -> its record
        self.wall: dict[int, float] = {}  # phase -> s from its group's start (E1-E6: the command's) to its last run
        self.run_count = 0  # E1-E6's runs flown
        self.errors: tuple[records.Row, ...] = ()  # E1-E6's runs that raised or whose plant failed
        self.draws: dict[str, Future] = {}  # experiment name -> the task drawing its figures

    def start_tuning(self) -> None:
        if self.tuning:
            self.executor = concurrent.futures.ThreadPoolExecutor(max_workers=1)  # one at a time: each uses every core
            self.pending = {kind: self.executor.submit(tune, kind, self.plan.folder) for kind in TUNED_KINDS}

    def stop_tuning(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)

    def phase(self, phase: int) -> dict[str, Study]:
        """A phase's studies; E1-E6's end with the tuned sweeps, in the kinds' order whatever the order the
        tunings ended in (E6's record lists them in that order)."""
        if phase != 1:
            return self.studies[phase]
        others = sorted(set(self.tuned_sweeps) - set(TUNED_KINDS))
        kinds = [k for k in (*TUNED_KINDS, *others) if k in self.tuned_sweeps]
        return {**self.studies[1], **{name: s for kind in kinds for name, s in self.tuned_sweeps[kind].items()}}

    def fly(self, engine: Engine, group: list[int], stream: TextIO, draw_on_workers: bool) -> None:
        """Fly the studies of the phases of `group` in one pool, with one progress bar, collecting each phase
        as its runs end; with `draw_on_workers`, hand each collected experiment's figures to the workers."""
        group_started = self.started if 1 in group else time.monotonic()
        chosen = [study for phase in group for study in self.phase(phase).values()]
        if not chosen and not self.pending:  # no run to fly (`--only` left this group's experiments out)
            for phase in group:
                self._collect(phase, time.monotonic() - group_started, engine if draw_on_workers else None)
            return
        names = ", ".join(m.NAME for m in modules_of(self.plan) if m.PHASE in group)
        tally = Tally("experiments" if 1 in group else names, stream)
        for study in chosen:
            tally.expect(study)
        if self.pending:
            tally.reserve(e6.tuned_reserve(self.plan))
        else:
            tally.settle()
        waiting = list(group)
        try:
            tally.start()
            runner = Runner(engine, tally)
            runner.add_all(chosen)
            while True:
                self._arrived(runner, tally)
                while waiting and self._ready(waiting[0]):  # in order: a phase's records see the earlier ones'
                    self._collect(waiting.pop(0), time.monotonic() - group_started, engine if draw_on_workers else None)
                if self.pending:
                    tally.bar.set_postfix_str(f"tuning {', '.join(self.pending)} ...")
                if not runner.step(RESULT_TIMEOUT_S):
                    if not self.pending:
                        break
                    concurrent.futures.wait(self.pending.values(), RESULT_TIMEOUT_S,
                                            concurrent.futures.FIRST_COMPLETED)
                    tally.bar.refresh()
        finally:
            tally.close()
        if 1 in group:
            print("experiments: reading the runs back, drawing the figures, writing the report", file=stream,
                  flush=True)

    def _arrived(self, runner: Runner, tally: Tally) -> None:
        """Start E6's tuned sweeps of the kinds whose tuning has ended."""
        for kind in [kind for kind, future in self.pending.items() if future.done()]:
            self.tuned[kind] = self.pending.pop(kind).result()
            self.tuned_sweeps[kind] = e6.tuned_studies(self.plan, {kind: self.tuned[kind]})
            for study in self.tuned_sweeps[kind].values():
                tally.expect(study)
                runner.add(study)
            if not self.pending:
                tally.settle()

    def _ready(self, phase: int) -> bool:
        return (phase != 1 or not self.pending) and all(s.finished for s in self.phase(phase).values())

    def _collect(self, phase: int, wall_time: float, engine: Engine | None) -> None:
        """The records of a phase whose runs are done; with `engine`, its experiments' figures handed to the
        workers (below every run in priority, the costlier first)."""
        self.wall[phase] = wall_time
        found = {name: study.outcomes or [] for name, study in self.phase(phase).items()}
        self.done = collect(self.plan, phase, found, self.done, self.tuned, self.tuning_note, wall_time)
        if phase == 1:
            unique = list({o.job.key: o for outcomes in found.values() for o in outcomes}.values())  # each run once
            self.run_count = sum(o.folder is not None for o in unique)
            self.errors = tuple(dataclasses.replace(records.row(self.plan.folder, o, FAILURE_KEYS),
                                                    error=o.error or o.fault)
                                for o in unique if o.error is not None or o.fault is not None)
        if engine is not None:
            partial = self.results()
            for m in ran(partial):
                if phase == m.PHASE:
                    self.draws[m.NAME] = engine.submit(draw, self.plan.folder, partial, (m.NAME,), key=f"draw-{m.NAME}",
                                                       priority=DRAW_PRIORITY - 1.0 / getattr(m, "DRAW_COST_S", 1.0))

    def figures(self) -> dict[str, tuple[records.Figure, ...]]:
        """The figures the workers drew, by report section, listed in the registry's order (as one process
        drawing them all lists them)."""
        made: dict[str, list[records.Figure]] = {}
        for m in EXPERIMENTS:
            if m.NAME in self.draws:
                try:
                    found = self.draws[m.NAME].result()
                except Exception as exc:  # the workers it went to died
                    raise WorkerDied(f"the figures of {m.NAME} were lost: {type(exc).__name__}: {exc}"
                                     .splitlines()[0]) from None
                for section, items in found.items():
                    made.setdefault(section, []).extend(items)
        return {section: tuple(items) for section, items in made.items()}

    def results(self) -> Results:
        """The records so far, without figures."""
        plan = self.plan
        return Results(
            quick=plan.config.quick, workers=self.workers, link=plan.link, wall_time_s=self.wall[1],
            config=plan.config, fmus={name: relative(path, REPO_ROOT) for name, path in plan.fmus.items()},
            run_count=self.run_count, thesis_e1_speeds=e1.THESIS_E1_SPEEDS,
            thesis_e1_error_speeds=e1.THESIS_E1_ERROR_SPEEDS, thesis_steady_error=e4.THESIS_STEADY_ERROR,
            experiments=dict(self.done), errors=self.errors)


def collect(plan: Plan, phase: int, outcomes: Mapping[str, list[Outcome]], done: Mapping[str, Any],
            tuned: Mapping[str, Tuned], tuning_note: str | None, wall_time: float) -> dict[str, Any]:
    """The records of the experiments of a phase (in the registry's order, each seeing those before it),
    added to `done`."""
    done = dict(done)
    for m in modules_of(plan):
        if phase == m.PHASE:
            done[m.NAME] = m.collect(Collected(plan, outcomes, dict(done), tuned, tuning_note, wall_time))
    return done


def draw(folder: Path, results: Results, names: Iterable[str] | None = None) -> dict[str, tuple[records.Figure, ...]]:
    """The figures of the experiments `names` (default: every one with a record) into folder/figures, by
    report section; a task on a worker (pooled), or in this process at the end (phased)."""
    from planner_controller.studies.report_figures import Figures  # matplotlib only once the runs are done

    chosen = set(names) if names is not None else None
    f = Figures(folder)
    for m in ran(results):
        if chosen is None or m.NAME in chosen:
            m.draw(f, results)
    return {section: tuple(items) for section, items in f.made.items()}


def summary(result: ExperimentResult) -> str:
    """The lines the command prints: where the report is, the headline numbers, the wall time."""
    r = result.records
    lines = [f"report: {result.report}"]
    e1_, e6_ = r.get(e1.E1), r.get(e6.E6)
    for kind, s in e1_.sweeps.items() if e1_ else ():
        lines.append(f"  E1 {kind}: highest safe v_max {speed(s.max_safe_v_max)} m/s "
                     f"(thesis {s.thesis_max_safe_v_max} m/s)")
    for s in e6_.sweeps if e6_ else ():
        if s.k is not None:
            lines.append(f"  E6 asr {s.gains} k={s.k:.4g}: highest safe v_max {speed(s.max_safe_v_max)} m/s")
    ratios = [x.max_ratio for x in e6_.double_integrator.rows if x.max_ratio is not None] if e6_ else []
    if ratios:
        lines.append(f"  E6 double integrator: max error / bound {max(ratios):.3f}")
    if result.errors:
        lines.append(f"  {result.errors} run(s) failed (an error or a plant fault): see 'Runs that failed'")
    if any(m.PHASE == 1 for m in ran(r)):
        lines.append(f"  E1-E6: {r.run_count} runs in {r.wall_time_s:.1f} s of wall time")
    e7_ = r.get(e7.E7)
    if e7_:
        lines.append(f"  E7: {e7_.run_count} runs in {e7_.wall_time_s:.1f} s of wall time")
        for claim, verdict, _ in e7.verdicts(r):
            if verdict != e7.NOT_RUN:
                lines.append(f"  {verdict}: {claim}")
    lines.append(f"wall time: {result.wall_time_s:.1f} s")
    return "\n".join(lines)


def main(args: Any) -> int:
    """`python -m planner_controller experiments [--quick] [--out DIR] [--workers N] [--link inproc|udp]`
    (exits.py's codes: 0 every run flew, 1 some run failed, 2 a bad argument, 3 a worker died, 130 the user
    interrupted)."""
    try:
        result = run_experiments(args.out, QUICK if args.quick else FULL, args.workers, link=args.link,
                                 schedule=args.schedule, run_figures=args.run_figures, only=args.only)
    except ExperimentInputError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_BAD_INPUT
    except WorkerDied as exc:
        print(f"experiments: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        print("experiments: interrupted by the user", file=sys.stderr)
        return EXIT_INTERRUPTED
    print(summary(result))
    return EXIT_INCOMPLETE if result.errors else EXIT_OK
